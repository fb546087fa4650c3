"""Forward semantics of the reference: names, dilations, causality, masking, frames."""

import itertools
import math

import numpy as np
import pytest
import torch

from streetcross_ref import IATCNN, IATCNNConfig
from streetcross_ref.ia_tcnn import CausalConv1d
from streetcross_ref.scenes import random_scene

VARIANTS = ("ia_tcnn", "ia_linconv", "ia_drestcnn")


def small_config(**overrides) -> IATCNNConfig:
    base = {"profile": "xy", "n_max": 3, "t_obs": 8, "t_pred": 12, "kernel": 3, "filters": 8}
    return IATCNNConfig(**{**base, **overrides})


def seeded_model(config: IATCNNConfig, seed: int = 0) -> IATCNN:
    torch.manual_seed(seed)
    return IATCNN(config).double()


def scene(config: IATCNNConfig, batch: int = 3, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    window, mask = random_scene(np.random.default_rng(seed), batch, config.n_max, config.t_obs, config.profile)
    return torch.from_numpy(window).double(), torch.from_numpy(mask).double()


def expected_state_dict(config: IATCNNConfig) -> dict[str, tuple[int, ...]]:
    """The names and shapes of SPEC section 4, written out independently of the model."""
    f, k, n = config.filters, config.kernel, config.convs_per_block
    shapes = {}
    for b in range(3):
        if b == 1 and config.variant == "ia_drestcnn":
            for conv in ("conv_a", "conv_b"):
                shapes[f"blocks.1.{conv}.weight"] = (f, f, k)
                shapes[f"blocks.1.{conv}.bias"] = (f,)
            continue
        for j in range(n):
            cin = config.in_channels if (b, j) == (0, 0) else f
            shapes[f"blocks.{b}.convs.{j}.weight"] = (f, cin, k)
            shapes[f"blocks.{b}.convs.{j}.bias"] = (f,)
    shapes["head.weight"] = (config.n_max * config.head_params, f)
    shapes["head.bias"] = (config.n_max * config.head_params,)
    return shapes


@pytest.mark.parametrize(
    "variant,n,profile,mask_channel",
    [
        (v, n, p, m)
        for v, n, p, m in itertools.product(VARIANTS, (1, 2, 3), ("xy", "pose"), (True, False))
        if not (v == "ia_linconv" and n != 1)
    ],
)
def test_state_dict_names_and_shapes_match_spec(variant, n, profile, mask_channel):
    config = small_config(variant=variant, convs_per_block=n, profile=profile, mask_channel=mask_channel)
    model = IATCNN(config)
    got = {name: tuple(t.shape) for name, t in model.state_dict().items()}
    assert got == expected_state_dict(config)
    assert list(model.buffers()) == []


def test_spec_sizes_of_the_real_network():
    config = IATCNNConfig(profile="pose", n_max=16, t_obs=8, t_pred=12)
    shapes = {name: tuple(t.shape) for name, t in IATCNN(config).state_dict().items()}
    assert shapes["blocks.0.convs.0.weight"] == (128, 16 * 6, 30)
    assert shapes["head.weight"] == (160, 128)


@pytest.mark.parametrize(
    "variant,n,dilations",
    [
        ("ia_tcnn", 1, [[1], [2], [3]]),
        ("ia_tcnn", 2, [[1, 2], [3, 4], [5, 6]]),
        ("ia_linconv", 1, [[1], [1], [1]]),
        ("ia_drestcnn", 1, [[1], [2, 2], [3]]),
        ("ia_drestcnn", 2, [[1, 2], [3, 3], [4, 5]]),
    ],
)
def test_dilation_schedule(variant, n, dilations):
    config = small_config(variant=variant, convs_per_block=n)
    assert config.dilations() == dilations
    model = IATCNN(config)
    got = [[m.dilation[0] for m in block.modules() if isinstance(m, CausalConv1d)] for block in model.blocks]
    assert got == dilations


@pytest.mark.parametrize("variant,n", [("ia_tcnn", 1), ("ia_tcnn", 2), ("ia_linconv", 1), ("ia_drestcnn", 1), ("ia_drestcnn", 2)])
def test_receptive_field_follows_the_dilations(variant, n):
    """The last output step depends on inputs back to (k-1) * (sum of dilations) steps, no further."""
    config = small_config(variant=variant, convs_per_block=n, t_obs=40, t_pred=10)
    model = seeded_model(config)
    x = torch.randn(1, config.in_channels, config.length, dtype=torch.float64, requires_grad=True)
    model.run_blocks(x)[-1][0, :, -1].sum().backward()
    reach = (config.kernel - 1) * sum(sum(d) for d in config.dilations())
    influence = x.grad.abs().sum(dim=(0, 1))
    earliest = int(torch.nonzero(influence)[0])
    assert earliest == config.length - 1 - reach


@pytest.mark.parametrize("variant", VARIANTS)
def test_blocks_are_causal(variant):
    config = small_config(variant=variant, convs_per_block=1 if variant == "ia_linconv" else 2)
    model = seeded_model(config)
    x = torch.randn(2, config.in_channels, config.length, dtype=torch.float64)
    before = model.run_blocks(x)
    for t in (0, 1, 5, config.t_obs, config.length - 1):
        changed = x.clone()
        changed[:, :, t:] = 100.0 * torch.randn_like(changed[:, :, t:])
        after = model.run_blocks(changed)
        for a, b in zip(before, after):
            torch.testing.assert_close(a[:, :, :t], b[:, :, :t], rtol=0, atol=1e-12)
            assert not torch.allclose(a[:, :, t:], b[:, :, t:])


@pytest.mark.parametrize("variant", VARIANTS)
def test_future_frames_of_the_window_do_not_reach_earlier_blocks(variant):
    config = small_config(variant=variant)
    model = seeded_model(config)
    window, mask = scene(config)
    t = 4
    changed_window, changed_mask = window.clone(), mask.clone()
    changed_window[:, :, t:] += 3.0
    changed_mask[:, :, t:] = 1.0
    with torch.no_grad():
        before = model(window, mask, trace=True)
        after = model(changed_window, changed_mask, trace=True)
    for name in ("trace.input", "trace.block0", "trace.block1", "trace.block2"):
        torch.testing.assert_close(before[name][:, :t], after[name][:, :t], rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    "variant,profile,origin,mask_channel",
    [
        ("ia_tcnn", "xy", "robot", True),
        ("ia_tcnn", "pose", "centroid", True),
        ("ia_linconv", "xy", "centroid", False),
        ("ia_drestcnn", "pose", "robot", True),
    ],
)
def test_masked_garbage_does_not_change_outputs(variant, profile, origin, mask_channel):
    config = small_config(variant=variant, profile=profile, origin=origin, mask_channel=mask_channel, input_scale=0.5)
    model = seeded_model(config)
    window, mask = scene(config)
    hidden = mask == 0
    other = window.clone()
    other[hidden] = torch.tensor([float("nan"), float("inf"), -7e30, 0.0])[
        torch.arange(int(hidden.sum())) % 4
    ][:, None].double()
    with torch.no_grad():
        want = model(window, mask, trace=True)
        got = model(other, mask, trace=True)
    for name in want:
        assert torch.equal(want[name], got[name]), name


def test_residual_and_origin_against_hand_computation():
    """Zero convs and head weights: the head output is its bias, so every output is known by hand."""
    config = IATCNNConfig(
        profile="pose", n_max=2, t_obs=3, t_pred=2, kernel=2, filters=4, origin="centroid", input_scale=0.5
    )
    model = IATCNN(config).double()
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
        # slot 0: mu (0.5, -1.0, 0.3), log sigma (ln 2, 0, ln 4), r = atanh(0.5), q (3, 4), m = 0
        # slot 1: everything zero
        model.head.bias[:10] = torch.tensor([0.5, -1.0, 0.3, math.log(2), 0.0, math.log(4), math.atanh(0.5), 3.0, 4.0, 0.0])
    window = torch.zeros(2, 2, 3, 5, dtype=torch.float64)
    window[0, 0, :, :2] = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]])
    window[0, 1, :, :2] = torch.tensor([[10.0, 0.0], [20.0, 0.0], [999.0, 999.0]])
    window[..., 2] = 1.5
    mask = torch.tensor([[[1.0, 1.0, 1.0], [1.0, 1.0, 0.0]], [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]], dtype=torch.float64)
    with torch.no_grad():
        out = model(window, mask, trace=True)

    # Element 0: centroid of the last valid positions (5, 6) and (20, 0).
    assert out["trace.origin"].tolist() == [[12.5, 3.0], [0.0, 0.0]]
    # Normalised last positions: slot 0 (-3.75, 1.5), slot 1 (3.75, -1.5).
    # slot 0: ((0.5 - 3.75) / 0.5 + 12.5, (-1.0 + 1.5) / 0.5 + 3.0, 0.3 / 0.5)
    expected_mean = torch.tensor([[6.0, 4.0, 0.6], [20.0, 0.0, 0.0]], dtype=torch.float64)
    torch.testing.assert_close(out["mean"][0], expected_mean[:, None, :].expand(2, 2, 3))
    torch.testing.assert_close(out["sigma"][0, 0], torch.tensor([[4.0, 2.0, 8.0]] * 2, dtype=torch.float64))
    torch.testing.assert_close(out["sigma"][0, 1], torch.full((2, 3), 2.0, dtype=torch.float64))
    torch.testing.assert_close(out["rho"][0, 0], torch.tensor([0.5, 0.5], dtype=torch.float64))
    torch.testing.assert_close(out["quat"][0, 0], torch.tensor([[0.6, 0.8]] * 2, dtype=torch.float64))
    assert out["quat"][0, 1].abs().max() == 0.0  # a zero quaternion stays zero (eps floor)
    assert out["p_valid"].eq(0.5).all()
    # Element 1 is empty: origin 0, no offset, only the head bias scaled back.
    torch.testing.assert_close(out["mean"][1, 0], torch.tensor([[1.0, -2.0, 0.6]] * 2, dtype=torch.float64))
    torch.testing.assert_close(out["mean"][1, 1], torch.zeros(2, 3, dtype=torch.float64))
    # Input tensor: slot-major channels (x', y', v', qw, qz, mask), frame 2 of slot 1 masked out.
    expected_input_t2 = [(5 - 12.5) * 0.5, (6 - 3) * 0.5, 0.75, 0, 0, 1, 0, 0, 0, 0, 0, 0]
    assert out["trace.input"][0, 2].tolist() == expected_input_t2
    assert out["trace.input"][:, 3:].abs().max() == 0.0  # T_pred zero frames


def test_without_residual_the_mean_is_the_head_in_the_callers_frame():
    config = IATCNNConfig(profile="xy", n_max=1, t_obs=2, t_pred=1, kernel=2, filters=2, residual=False, origin="centroid", input_scale=0.5)
    model = IATCNN(config).double()
    with torch.no_grad():
        for p in model.parameters():
            p.zero_()
        model.head.bias[:2] = torch.tensor([0.5, -1.0])
    window = torch.tensor([[[[4.0, 8.0], [6.0, 10.0]]]], dtype=torch.float64)
    mask = torch.ones(1, 1, 2, dtype=torch.float64)
    with torch.no_grad():
        out = model(window, mask)
    assert out["mean"][0, 0, 0].tolist() == [0.5 / 0.5 + 6.0, -1.0 / 0.5 + 10.0]


@pytest.mark.parametrize("profile", ["xy", "pose"])
def test_output_and_trace_shapes(profile):
    config = small_config(profile=profile, variant="ia_drestcnn")
    window, mask = scene(config, batch=2)
    with torch.no_grad():
        out = seeded_model(config)(window, mask, trace=True)
    b, n, tp, L, f = 2, config.n_max, config.t_pred, config.length, config.filters
    dims = 3 if profile == "pose" else 2
    expected = {
        "mean": (b, n, tp, dims),
        "sigma": (b, n, tp, dims),
        "rho": (b, n, tp),
        "p_valid": (b, n, tp),
        "trace.input": (b, L, config.in_channels),
        "trace.origin": (b, 2),
        "trace.block0": (b, L, f),
        "trace.block1": (b, L, f),
        "trace.block2": (b, L, f),
        "trace.head": (b, tp, n * config.head_params),
    }
    if profile == "pose":
        expected["quat"] = (b, n, tp, 2)
    assert {name: tuple(t.shape) for name, t in out.items()} == expected
    assert (out["sigma"] > 0).all() and (out["rho"].abs() < 1).all()
    assert ((out["p_valid"] > 0) & (out["p_valid"] < 1)).all()
    if profile == "pose":
        torch.testing.assert_close(out["quat"].norm(dim=-1), torch.ones(b, n, tp, dtype=torch.float64))
