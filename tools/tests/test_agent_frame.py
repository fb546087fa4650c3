"""The agent frame of the reference (SPEC section 1, "Agent frame"): what an ego sees and how
its outputs return to the caller's frame, checked against properties that hold by construction."""

import math

import numpy as np
import pytest
import torch

from streetcross_ref import IATCNN, IATCNNConfig
from streetcross_ref.ia_tcnn import ego_views
from streetcross_ref.scenes import agent_scene, random_scene


def agent_config(**overrides) -> IATCNNConfig:
    base = {"profile": "xy", "n_max": 5, "t_obs": 8, "t_pred": 12, "kernel": 5, "filters": 8,
            "frame": "agent", "neighbours": 3, "residual_base": "constant_velocity"}
    return IATCNNConfig(**{**base, **overrides})


def seeded(config: IATCNNConfig, seed: int = 0) -> IATCNN:
    torch.manual_seed(seed)
    model = IATCNN(config).double()
    with torch.no_grad():  # a head that is not near zero, so the outputs carry the network
        model.head.weight.mul_(5.0)
    return model


def moving_scene(config: IATCNNConfig, batch: int = 2, seed: int = 0):
    """Every slot full (every agent walks, so every heading is defined)."""
    window, _ = random_scene(np.random.default_rng(seed), batch, config.n_max, config.t_obs, config.profile)
    mask = np.ones(window.shape[:3], np.float32)
    return torch.from_numpy(window).double(), torch.from_numpy(mask).double()


def turn(window: torch.Tensor, angle: float, shift: tuple[float, float], profile: str) -> torch.Tensor:
    c, s = math.cos(angle), math.sin(angle)
    x, y = window[..., 0], window[..., 1]
    out = window.clone()
    out[..., 0] = c * x - s * y + shift[0]
    out[..., 1] = s * x + c * y + shift[1]
    if profile == "pose":
        ch, sh = math.cos(angle / 2), math.sin(angle / 2)
        qw, qz = window[..., 3], window[..., 4]
        out[..., 3] = qw * ch - qz * sh
        out[..., 4] = qz * ch + qw * sh
    return out


def covariance(out: dict, dims=slice(0, 2)) -> torch.Tensor:
    sx, sy, r = out["sigma"][..., 0], out["sigma"][..., 1], out["rho"]
    return torch.stack([torch.stack([sx * sx, r * sx * sy], -1), torch.stack([r * sx * sy, sy * sy], -1)], -2)


@pytest.mark.parametrize("profile", ["xy", "pose"])
def test_a_turned_and_shifted_world_turns_and_shifts_every_output(profile):
    config = agent_config(profile=profile, input_scale=0.5)
    model = seeded(config)
    window, mask = moving_scene(config)
    angle, shift = 0.7, (3.0, -2.0)
    with torch.no_grad():
        base = model(window, mask)
        moved = model(turn(window, angle, shift, profile), mask)
    c, s = math.cos(angle), math.sin(angle)
    rot = torch.tensor([[c, -s], [s, c]], dtype=torch.float64)
    want_mean = base["mean"][..., :2] @ rot.T + torch.tensor(shift, dtype=torch.float64)
    assert torch.allclose(moved["mean"][..., :2], want_mean, atol=1e-9)
    want_cov = rot @ covariance(base) @ rot.T
    assert torch.allclose(covariance(moved), want_cov, atol=1e-9)
    assert torch.allclose(moved["p_valid"], base["p_valid"], atol=1e-12)
    if profile == "pose":
        assert torch.allclose(moved["mean"][..., 2], base["mean"][..., 2], atol=1e-9)
        yaw = 2 * torch.atan2(base["quat"][..., 1], base["quat"][..., 0]) + angle
        want = torch.stack([torch.cos(yaw / 2), torch.sin(yaw / 2)], -1)
        # q and -q are one heading
        err = torch.minimum((moved["quat"] - want).abs().amax(-1), (moved["quat"] + want).abs().amax(-1))
        assert err.max() < 1e-9


def test_permuting_slots_permutes_the_outputs():
    config = agent_config()
    model = seeded(config)
    window, mask = moving_scene(config)
    perm = torch.tensor([3, 0, 4, 1, 2])
    with torch.no_grad():
        base = model(window, mask)
        permuted = model(window[:, perm], mask[:, perm])
    for name in ("mean", "sigma", "rho", "p_valid"):
        assert torch.allclose(permuted[name], base[name][:, perm], atol=1e-10), name


def test_an_ego_sees_only_its_k_nearest_neighbours():
    config = agent_config(n_max=5, neighbours=2)
    model = seeded(config)
    window, mask = moving_scene(config, batch=1)
    with torch.no_grad():
        base = model(window, mask)
        views = ego_views(window, mask > 0.5, config)
    far = views["neighbours"][0].tolist()
    farthest = [s for s in range(1, 5) if s not in far]
    # Moving an agent that is not among ego 0's neighbours far away changes nothing for ego 0.
    moved = window.clone()
    moved[0, farthest[-1], :, :2] += 1000.0
    with torch.no_grad():
        out = model(moved, mask)
    assert torch.allclose(out["mean"][0, 0], base["mean"][0, 0], atol=1e-10)


def test_neighbours_are_nearest_first_ties_to_the_lower_slot_and_minus_one_when_missing():
    config = agent_config(n_max=5, neighbours=6)
    window = torch.zeros(1, 5, 8, 2, dtype=torch.float64)
    mask = torch.ones(1, 5, 8, dtype=torch.float64)
    for slot, (x, y) in enumerate([(0, 0), (2, 0), (0, 2), (1, 0), (9, 9)]):
        window[0, slot, :, 0] = x
        window[0, slot, :, 1] = y
    mask[0, 4] = 0.0  # slot 4 never valid
    views = ego_views(window, mask > 0.5, config)
    assert views["neighbours"][0].tolist() == [3, 1, 2, -1, -1, -1]  # 1 and 2 tie at 2 m: lower slot first
    assert views["neighbours"][4].tolist() == [-1] * 6
    assert not views["seen"][4]
    assert views["input"][4].abs().max() == 0


def test_standing_and_single_frame_agents_keep_heading_zero_and_empty_slots_get_the_defaults():
    config = agent_config(n_max=6, neighbours=3)
    window, mask = agent_scene(np.random.default_rng(1), 3, config.n_max, config.t_obs, "xy")
    window, mask = torch.from_numpy(window).double(), torch.from_numpy(mask).double()
    views = ego_views(window, mask > 0.5, config)
    assert views["pose"][1, 2] == 0.0  # element 0, slot 1: one valid frame
    assert views["pose"][config.n_max + config.n_max - 2, 2] == 0.0  # element 1: the standing agent
    assert (views["neighbours"][config.n_max : 2 * config.n_max][views["seen"][config.n_max : 2 * config.n_max]]
            == -1).sum(-1).min() >= 1  # fewer neighbours than K
    model = seeded(config)
    with torch.no_grad():
        out = model(window, mask)
    empty = ~(mask > 0.5).any(-1)
    assert empty[2].all()
    assert (out["mean"][empty] == 0).all() and (out["sigma"][empty] == 1).all()
    assert (out["rho"][empty] == 0).all() and (out["p_valid"][empty] == 0).all()
    assert torch.isfinite(out["mean"]).all()


def test_head_has_one_agents_rows_and_extensions_are_written_only_when_not_default():
    config = agent_config()
    model = IATCNN(config)
    assert tuple(model.head.weight.shape) == (6, 8)
    assert config.in_channels == 4 * 3
    d = config.to_dict()
    assert d["frame"] == "agent" and d["neighbours"] == 3 and "heading_min_step" not in d
    scene = IATCNNConfig(profile="xy", n_max=3, t_obs=8, t_pred=12)
    assert not {"frame", "neighbours", "heading_min_step"} & set(scene.to_dict())
    assert IATCNNConfig.from_dict(d) == config


@pytest.mark.parametrize("frame", ["agent", "scene"])
@pytest.mark.parametrize("profile", ["xy", "pose"])
def test_sigma_floor_adds_an_isotropic_covariance_that_grows_with_the_step(frame, profile):
    config = agent_config(profile=profile, frame=frame, input_scale=0.25)
    floor = 0.07
    plain, with_floor = seeded(config), seeded(IATCNNConfig(**{**config.__dict__, "sigma_floor": floor}))
    window, mask = agent_scene(np.random.default_rng(3), 3, config.n_max, config.t_obs, profile)
    window, mask = torch.from_numpy(window).double(), torch.from_numpy(mask).double()
    with torch.no_grad():
        base, got = plain(window, mask), with_floor(window, mask)
    for name in ("mean", "p_valid") + (("quat",) if profile == "pose" else ()):
        assert torch.equal(got[name], base[name]), name
    # In metres of the caller's frame, whatever input_scale is: step k gets (floor * (k + 1))^2 I.
    f = floor * torch.arange(1, config.t_pred + 1, dtype=torch.float64)
    want = covariance(base) + (f * f)[:, None, None] * torch.eye(2, dtype=torch.float64)
    predicted = (mask > 0.5).any(-1) if frame == "agent" else torch.ones(mask.shape[:2], dtype=torch.bool)
    assert torch.allclose(covariance(got)[predicted], want[predicted], rtol=1e-12, atol=1e-12)
    # Agent-frame slots with no valid frame keep the empty-slot values; the speed sigma is unchanged.
    assert torch.equal(got["sigma"][~predicted], base["sigma"][~predicted])
    assert torch.equal(got["sigma"][..., 2:], base["sigma"][..., 2:])


def test_sigma_floor_leaves_arcp_g_unchanged():
    from streetcross_ref.arcp import ARCP
    from streetcross_ref.config import ARCPConfig

    for frame in ("agent", "scene"):
        tcnn = agent_config(frame=frame, input_scale=0.5)
        g = []
        for floor in (0.0, 0.3):
            cfg = ARCPConfig(tcnn=IATCNNConfig(**{**tcnn.__dict__, "sigma_floor": floor}), attenet=None,
                             modalities=("motion",), motion_channels=4, motion_h=2, motion_w=2)
            torch.manual_seed(0)
            model = ARCP(cfg).double().eval()
            window, mask = agent_scene(np.random.default_rng(1), 3, tcnn.n_max, tcnn.t_obs, "xy")
            with torch.no_grad():
                out = model(window=torch.from_numpy(window).double(), mask=torch.from_numpy(mask).double(),
                            trace=True)
            g.append((out["trace.g"], out["tcnn.sigma"]))
        assert torch.equal(g[0][0], g[1][0]), frame
        assert not torch.equal(g[0][1], g[1][1]), frame
