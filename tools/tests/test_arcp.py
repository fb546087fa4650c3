"""ARCP reference: config, weight names, G and the NHWC orders, export and goldens (SPEC sections 3 and 4)."""

import copy
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

import export_weights
from streetcross_ref import ConfigError, IATCNNConfig, read_safetensors
from streetcross_ref.arcp import ARCP, random_arcp
from streetcross_ref.attenet import AtteNet
from streetcross_ref.config import ARCPConfig, AtteNetConfig, config_from_dict, config_from_json
from streetcross_ref.files import (
    arcp_reference_outputs,
    load_checkpoint,
    load_weights,
    save_checkpoint,
    stored_weights,
)
from streetcross_ref.ia_tcnn import IATCNN
from streetcross_ref.scenes import random_scene

TOOLS = Path(__file__).resolve().parent.parent
GOLDEN = TOOLS.parent / "tests" / "golden"
CASES = export_weights.ARCP_CASES

TCNN_XY = {"format_version": 1, "network": "ia_tcnn", "profile": "xy", "n_max": 3, "t_obs": 4, "t_pred": 2,
           "kernel": 3, "filters": 4}
TCNN_POSE = {**TCNN_XY, "profile": "pose", "origin": "centroid", "input_scale": 0.5}
ATTENET_TINY = {"format_version": 1, "network": "attenet", "width": 0.125, "units": [1, 1, 1, 1],
                "resize": 36, "size": 32}  # F5 1 x 1 x 256
ATTENET_SMALL = {**ATTENET_TINY, "resize": 72, "size": 64}  # F5 2 x 2 x 256
BASE = {"format_version": 1, "network": "arcp"}
DEFAULTS = {"modalities": ["image", "motion"], "motion_channels": 32, "motion_h": 7, "motion_w": 7,
            "fusion_pool": "avg", "threshold": 0.5, "trained_on": ""}


def arcp_config(**fields) -> ARCPConfig:
    """An ARCP config from JSON-style fields over BASE (sub-configs as dicts)."""
    return ARCPConfig.from_dict({**BASE, **fields})


def both(**fields) -> dict:
    return {"tcnn": TCNN_XY, "attenet": ATTENET_TINY, **fields}


def model_inputs(config: ARCPConfig, batch: int = 2, seed: int = 0, dtype=torch.float64) -> dict[str, torch.Tensor]:
    inputs = export_weights.arcp_inputs(np.random.default_rng(seed), batch, config)
    return {name: t.to(dtype) for name, t in inputs.items()}


def run(model: ARCP, inputs: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    with torch.no_grad():
        return model(**inputs, trace=True)


# --------------------------------------------------------------------------
# config


def test_defaults_are_filled_and_written_explicitly():
    config = arcp_config(tcnn=TCNN_XY, attenet=ATTENET_TINY)
    data = config.to_dict()
    assert data == {**BASE, "tcnn": IATCNNConfig.from_dict(TCNN_XY).to_dict(),
                    "attenet": AtteNetConfig.from_dict(ATTENET_TINY).to_dict(), **DEFAULTS}
    assert list(data) == ["format_version", "network", "tcnn", "attenet", *DEFAULTS]
    assert ARCPConfig.from_json(config.to_json()) == config
    assert config_from_json(config.to_json()) == config
    assert isinstance(config_from_dict(data), ARCPConfig)


@pytest.mark.parametrize(
    "fields,absent",
    [({"modalities": ["image"], "attenet": ATTENET_TINY}, "tcnn"),
     ({"modalities": ["motion"], "tcnn": TCNN_POSE, "motion_h": 3, "motion_w": 2}, "attenet")],
)
def test_an_unused_sub_config_is_absent_from_the_written_config(fields, absent):
    config = arcp_config(**fields)
    assert absent not in config.to_dict()
    assert getattr(config, absent) is None
    assert ARCPConfig.from_json(config.to_json()) == config


def test_integer_threshold_is_accepted_as_float():
    for value in (0, 1):
        config = arcp_config(**both(threshold=value))
        assert config.threshold == float(value) and isinstance(config.threshold, float)


@pytest.mark.parametrize(
    "fields,word",
    [
        ({"attenet": ATTENET_TINY}, "'tcnn'"),  # default modalities use motion
        ({"tcnn": TCNN_XY}, "'attenet'"),
        ({"modalities": ["image"], "tcnn": TCNN_XY, "attenet": ATTENET_TINY}, "unexpected field 'tcnn'"),
        ({"modalities": ["motion"], "tcnn": TCNN_XY, "attenet": ATTENET_TINY}, "unexpected field 'attenet'"),
        ({"modalities": ["motion"], "attenet": ATTENET_TINY}, "'tcnn'"),
        (both(modalities=[]), "modalities"),
        (both(modalities=["image", "image"]), "modalities"),
        (both(modalities=["image", "lidar"]), "modalities"),
        (both(modalities="image"), "modalities"),
        (both(modalities=[1]), "modalities"),
        (both(threshold=-0.1), "threshold"),
        (both(threshold=1.5), "threshold"),
        (both(threshold=float("nan")), "threshold"),
        (both(threshold="0.5"), "threshold"),
        (both(threshold=True), "threshold"),
        (both(motion_channels=0), "motion_channels"),
        (both(motion_channels=8.0), "motion_channels"),
        (both(motion_h=0), "motion_h"),
        (both(motion_w=-1), "motion_w"),
        (both(fusion_pool="max"), "fusion_pool"),
        (both(trained_on=3), "trained_on"),
        (both(dropout=0.5), "unknown fields ['dropout']"),
        (both(format_version=2), "format_version"),
        (both(network="ia_tcnn"), "network"),
        (both(tcnn={**TCNN_XY, "dropout": 0.1}), "tcnn: invalid ia_tcnn config: unknown fields ['dropout']"),
        (both(tcnn={**TCNN_XY, "network": "attenet"}), "tcnn: "),
        (both(attenet={**ATTENET_TINY, "units": [1, 1, 1]}), "attenet: invalid attenet config"),
        (both(tcnn=None), "tcnn: "),
        (both(attenet=[ATTENET_TINY]), "attenet: "),
    ],
)
def test_invalid_configs_are_rejected(fields, word):
    with pytest.raises(ConfigError) as error:
        ARCPConfig.from_dict({**BASE, **fields})
    assert word in str(error.value)


def test_every_problem_is_reported_in_one_error():
    with pytest.raises(ConfigError) as error:
        ARCPConfig.from_dict({**BASE, "modalities": ["image"], "tcnn": {**TCNN_XY, "kernel": 0},
                              "threshold": 2.0, "fusion_pool": "sum", "extra": 1})
    message = str(error.value)
    for word in ("'attenet'", "unexpected field 'tcnn'", "kernel", "threshold", "fusion_pool", "extra"):
        assert word in message, word


def test_python_constructor_validates_too():
    tcnn, attenet = IATCNNConfig.from_dict(TCNN_XY), AtteNetConfig.from_dict(ATTENET_TINY)
    assert ARCPConfig(tcnn=tcnn, attenet=attenet, modalities=["motion", "image"]).modalities == ("motion", "image")
    for kwargs in ({"tcnn": tcnn}, {"attenet": attenet}, {"tcnn": tcnn, "attenet": attenet, "threshold": 1.01},
                   {"tcnn": attenet, "attenet": attenet}, {"attenet": attenet, "modalities": ["image"], "tcnn": tcnn}):
        with pytest.raises(ConfigError):
            ARCPConfig(**kwargs)


# --------------------------------------------------------------------------
# names and shapes


@pytest.mark.parametrize(
    "fields,fusion_shapes",
    [
        # len(G) = 3 * 2 * 5 = 30; F5 2x2x256; C_m 8.
        (both(attenet=ATTENET_SMALL, motion_channels=8),
         {"motion": (2 * 2 * 8, 30), "fc1": (512, 256 + 8)}),
        (both(attenet=ATTENET_SMALL, motion_channels=8, fusion_pool="flatten", tcnn=TCNN_POSE),
         {"motion": (2 * 2 * 8, 3 * 2 * 7), "fc1": (512, 2 * 2 * (256 + 8))}),
        ({"modalities": ["image"], "attenet": ATTENET_SMALL, "fusion_pool": "flatten"},
         {"fc1": (512, 2 * 2 * 256)}),
        ({"modalities": ["image"], "attenet": ATTENET_SMALL}, {"fc1": (512, 256)}),
        ({"modalities": ["motion"], "tcnn": TCNN_XY, "motion_channels": 4, "motion_h": 3, "motion_w": 2},
         {"motion": (3 * 2 * 4, 30), "fc1": (512, 4)}),
        ({"modalities": ["motion"], "tcnn": TCNN_POSE, "motion_channels": 4, "motion_h": 3, "motion_w": 2,
          "fusion_pool": "flatten"},
         {"motion": (3 * 2 * 4, 42), "fc1": (512, 3 * 2 * 4)}),
    ],
)
def test_weight_names_and_shapes_follow_the_spec(fields, fusion_shapes):
    config = arcp_config(**fields)
    names = {name: tuple(t.shape) for name, t in ARCP(config).weights().items()}
    expected = {}
    if config.uses_motion:
        expected |= {f"tcnn.{n}": tuple(t.shape) for n, t in IATCNN(config.tcnn).state_dict().items()}
    if config.uses_image:
        expected |= {f"attenet.{n}": tuple(t.shape) for n, t in AtteNet(config.attenet).weights().items()}
    for layer, (out, inp) in {**fusion_shapes, "fc2": (2, 512)}.items():
        expected |= {f"fusion.{layer}.weight": (out, inp), f"fusion.{layer}.bias": (out,)}
    assert names == expected
    assert not any(name.endswith("num_batches_tracked") for name in names)
    assert list(names)[-2:] == ["fusion.fc2.weight", "fusion.fc2.bias"]


# --------------------------------------------------------------------------
# G, m, f


def hand_g(config: IATCNNConfig, window: np.ndarray, mask: np.ndarray, head: np.ndarray) -> np.ndarray:
    """G by loops straight from the SPEC: normalised frame, p_valid-weighted, slot-major, step, value."""
    batch, n_max, t_obs, _ = window.shape
    s, p, t_pred = config.input_scale, config.head_params, config.t_pred
    values = 7 if config.profile == "pose" else 5
    g = np.zeros((batch, n_max * t_pred * values))
    for b in range(batch):
        last = {}
        for n in range(n_max):
            frames = [t for t in range(t_obs) if mask[b, n, t] > 0.5]
            if frames:
                last[n] = window[b, n, frames[-1], :2]
        origin = np.zeros(2)
        if config.origin == "centroid" and last:
            origin = sum(last.values()) / len(last)
        for n in range(n_max):
            offset = (last[n] - origin) * s if (n in last and config.residual) else np.zeros(2)
            for t in range(t_pred):
                raw = head[b, t, n * p : (n + 1) * p]
                if config.profile == "pose":  # mu_x, mu_y, mu_v, s_x, s_y, s_v, r, q_w, q_z, m
                    vals = [raw[0] + offset[0], raw[1] + offset[1], raw[2],
                            math.exp(raw[3]), math.exp(raw[4]), math.exp(raw[5]), math.tanh(raw[6])]
                else:  # mu_x, mu_y, s_x, s_y, r, m
                    vals = [raw[0] + offset[0], raw[1] + offset[1], math.exp(raw[2]), math.exp(raw[3]),
                            math.tanh(raw[4])]
                p_valid = 1 / (1 + math.exp(-raw[-1]))
                for v, value in enumerate(vals):
                    g[b, (n * t_pred + t) * values + v] = value * p_valid
    return g


@pytest.mark.parametrize(
    "tcnn",
    [TCNN_XY, TCNN_POSE, {**TCNN_XY, "origin": "centroid", "input_scale": 0.25},
     {**TCNN_POSE, "residual": False, "mask_channel": False}],
    ids=["xy", "pose_centroid", "xy_centroid", "pose_no_residual"],
)
def test_g_order_and_p_valid_weighting_match_a_hand_computation(tcnn):
    config = arcp_config(modalities=["motion"], tcnn=tcnn, motion_channels=2, motion_h=1, motion_w=1)
    model = random_arcp(config, 5).double()
    inputs = model_inputs(config, batch=3, seed=1)  # element 2 is an empty scene
    out = run(model, inputs)
    tc = config.tcnn
    head = IATCNN(tc).double()
    head.load_state_dict(model.tcnn.state_dict())
    with torch.no_grad():
        raw = head(inputs["window"], inputs["mask"], trace=True)["trace.head"]
    want = hand_g(tc, inputs["window"].numpy(), inputs["mask"].numpy(), raw.numpy())
    assert out["trace.g"].shape == (3, tc.n_max * tc.t_pred * config.g_values) == want.shape
    np.testing.assert_allclose(out["trace.g"].numpy(), want, rtol=1e-12, atol=1e-12)


def test_g_is_the_normalised_frame_not_the_callers():
    """mu_xy / p_valid = (mean - origin) * input_scale and sigma / p_valid = sigma_out * input_scale."""
    config = arcp_config(modalities=["motion"], tcnn=TCNN_POSE, motion_channels=2, motion_h=1, motion_w=1)
    model = random_arcp(config, 6).double()
    out = run(model, model_inputs(config, batch=2, seed=2))
    tc, s = config.tcnn, config.tcnn.input_scale
    g = out["trace.g"].reshape(2, tc.n_max, tc.t_pred, 7)
    unweighted = g / out["tcnn.p_valid"][..., None]
    origin = model.tcnn(*model_inputs(config, batch=2, seed=2).values(), trace=True)["trace.origin"].detach()
    assert origin.abs().max() > 1  # centroid: the two frames really differ
    torch.testing.assert_close(unweighted[..., :2], (out["tcnn.mean"][..., :2] - origin[:, None, None]) * s)
    torch.testing.assert_close(unweighted[..., 2], out["tcnn.mean"][..., 2] * s)
    torch.testing.assert_close(unweighted[..., 3:6], out["tcnn.sigma"] * s)
    torch.testing.assert_close(unweighted[..., 6], out["tcnn.rho"])


def motion_only(pool: str, channels: int = 4, h: int = 3, w: int = 2) -> ARCP:
    config = arcp_config(modalities=["motion"], tcnn=TCNN_XY, motion_channels=channels, motion_h=h, motion_w=w,
                         fusion_pool=pool)
    return random_arcp(config, 7).double()


def test_m_reshapes_the_motion_outputs_as_h_w_c():
    model = motion_only("flatten")
    h, w, c = 3, 2, 4
    with torch.no_grad():
        model.fusion.motion.weight.zero_()
        model.fusion.motion.bias.copy_(torch.arange(h * w * c, dtype=torch.float64) / 10 - 1)
    out = run(model, model_inputs(model.config))
    for hh in range(h):
        for ww in range(w):
            for cc in range(c):
                want = F.elu(torch.tensor((hh * w + ww) * c + cc, dtype=torch.float64) / 10 - 1)
                assert torch.allclose(out["trace.m"][:, hh, ww, cc], want), (hh, ww, cc)
    assert torch.equal(out["trace.f"], out["trace.m"].reshape(2, -1))  # flatten (h, w, c) of m alone


def test_permuting_channels_changes_the_flatten_in_the_stated_way():
    """Reordering m's channels (rows of fusion.motion within each (h, w)) reorders f's entries
    (h * W + w) * C + c the same way, and the matching column permutation of fc1 undoes it."""
    model = motion_only("flatten")
    h, w, c = 3, 2, 4
    inputs = model_inputs(model.config)
    before = run(model, inputs)
    perm = torch.tensor([2, 0, 3, 1])
    rows = torch.tensor([(hh * w + ww) * c + int(perm[cc]) for hh in range(h) for ww in range(w) for cc in range(c)])
    permuted = copy.deepcopy(model)
    with torch.no_grad():
        permuted.fusion.motion.weight.copy_(model.fusion.motion.weight[rows])
        permuted.fusion.motion.bias.copy_(model.fusion.motion.bias[rows])
    after = run(permuted, inputs)
    assert torch.equal(after["trace.m"], before["trace.m"][..., perm])
    assert torch.equal(after["trace.f"], before["trace.f"][:, rows])
    assert not torch.allclose(after["logits"], before["logits"])
    with torch.no_grad():
        permuted.fusion.fc1.weight.copy_(model.fusion.fc1.weight[:, rows])
    torch.testing.assert_close(run(permuted, inputs)["logits"], before["logits"], rtol=1e-12, atol=1e-12)
    # NCHW order would be a different vector: the flatten is NHWC.
    nchw = before["trace.m"].permute(0, 3, 1, 2).reshape(2, -1)
    assert not torch.equal(nchw, before["trace.f"])


def test_f_concatenates_f5_then_m_and_pools_as_configured():
    for pool in ("flatten", "avg"):
        config = arcp_config(**both(attenet=ATTENET_SMALL, motion_channels=8, fusion_pool=pool))
        model = random_arcp(config, 8).double()
        out = run(model, model_inputs(config))
        f_map = torch.cat([out["attenet.features"], out["trace.m"]], dim=-1)
        assert f_map.shape == (2, 2, 2, 256 + 8)
        want = f_map.reshape(2, -1) if pool == "flatten" else f_map.mean(dim=(1, 2))
        assert torch.equal(out["trace.f"], want), pool
        if pool == "flatten":  # entry (h * W + w) * C + c; F5's 256 channels first in every (h, w)
            assert torch.equal(out["trace.f"][:, 3 * 264 : 3 * 264 + 256], out["attenet.features"][:, 1, 1])
            assert torch.equal(out["trace.f"][:, 264 + 256 : 2 * 264], out["trace.m"][:, 0, 1])


def test_head_and_decision_outputs():
    config = arcp_config(**both(attenet=ATTENET_SMALL, motion_channels=8))
    model = random_arcp(config, 9).double()
    out = run(model, model_inputs(config))
    torch.testing.assert_close(out["trace.fc1"], F.elu(model.fusion.fc1(out["trace.f"])))
    torch.testing.assert_close(out["logits"], model.fusion.fc2(out["trace.fc1"]))
    torch.testing.assert_close(out["probs"], torch.softmax(out["logits"], dim=-1))
    assert torch.equal(out["p_cross"], out["probs"][:, 0])
    assert {n for n in out if n.startswith("tcnn.")} == {"tcnn.mean", "tcnn.sigma", "tcnn.rho", "tcnn.p_valid"}
    assert {n for n in out if n.startswith("attenet.")} == {"attenet.logits", "attenet.probs", "attenet.features"}


def test_dropout_only_in_training():
    config = arcp_config(modalities=["motion"], tcnn=TCNN_XY, motion_channels=4, motion_h=2, motion_w=2)
    model = random_arcp(config, 10).double()
    inputs = model_inputs(config)
    torch.testing.assert_close(run(model, inputs)["logits"], run(model, inputs)["logits"], rtol=0, atol=0)
    torch.manual_seed(0)
    trained = run(model.train(), inputs)
    assert not torch.allclose(trained["logits"], run(model.eval(), inputs)["logits"])


def test_inputs_are_checked():
    config = arcp_config(**both())
    model = random_arcp(config, 11)
    inputs = model_inputs(config, dtype=torch.float32)
    with pytest.raises(ValueError, match="image is required"):
        model(inputs["window"], inputs["mask"])
    with pytest.raises(ValueError, match="one B"):
        model(inputs["window"], inputs["mask"], inputs["image"][:1])
    image_only = random_arcp(arcp_config(modalities=["image"], attenet=ATTENET_TINY), 11)
    with pytest.raises(ValueError, match="window is not used"):
        image_only(inputs["window"], inputs["mask"], inputs["image"])
    assert image_only(image=inputs["image"])["p_cross"].shape == (2,)


def test_random_tcnn_is_the_random_ia_tcnn_of_the_seed():
    config = arcp_config(**both(attenet=ATTENET_SMALL, motion_channels=8))
    model = random_arcp(config, 12)
    alone = export_weights.random_model(config.tcnn, 12).state_dict()
    assert all(torch.equal(model.tcnn.state_dict()[n], t) for n, t in alone.items())
    assert not model.training and not model.attenet.training
    bn = model.attenet.bn_final
    assert not torch.all(bn.running_var == 1) and not torch.all(bn.running_mean == 0)


# --------------------------------------------------------------------------
# export


def write_config(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "arcp.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("modalities", [["image", "motion"], ["image"], ["motion"]])
def test_config_export_round_trip(tmp_path, modalities):
    data = {**BASE, "modalities": modalities, "motion_channels": 4, "motion_h": 2, "motion_w": 3}
    if "motion" in modalities:
        data["tcnn"] = TCNN_POSE
    if "image" in modalities:
        data["attenet"] = ATTENET_TINY
    weights_path, io_path = tmp_path / "r.safetensors", tmp_path / "r.io.safetensors"
    code = export_weights.main([
        "--config", str(write_config(tmp_path, data)), "--seed", "4", "--out", str(weights_path),
        "--example-out", str(io_path), "--batch", "3", "--example-seed", "6",
    ])
    assert code == 0
    config = ARCPConfig.from_dict(data)
    tensors, metadata = read_safetensors(weights_path)
    assert metadata == {"config": config.to_json()}
    expected = random_arcp(config, 4).weights()
    assert set(tensors) == set(expected)
    assert all(torch.equal(tensors[n], t) for n, t in expected.items())
    model = load_weights(weights_path)
    assert isinstance(model, ARCP) and not model.training and model.config == config

    io, io_metadata = read_safetensors(io_path)
    assert io_metadata == {"case": "r", "seed": "6", "weights": "r.safetensors"}
    inputs = {n: io[n] for n in ("window", "mask", "image") if n in io}
    assert set(inputs) == ({"window", "mask"} if "motion" in modalities else set()) | (
        {"image"} if "image" in modalities else set())
    again = arcp_reference_outputs(config, tensors, inputs)
    assert set(io) == set(inputs) | set(again)
    for name, tensor in again.items():
        assert torch.equal(io[name], tensor), name
    assert io["p_cross"].shape == (3,) and io["trace.fc1"].shape == (3, 512)
    if "motion" in modalities:
        assert io["trace.m"].shape == ((3, 1, 1, 4) if "image" in modalities else (3, 2, 3, 4))
        assert io["trace.g"].shape == (3, 3 * 2 * 7)


def test_checkpoint_export(tmp_path):
    config = arcp_config(**both(motion_channels=4, trained_on="toy"))
    model = random_arcp(config, 13)
    checkpoint, out = tmp_path / "m.pt", tmp_path / "m.safetensors"
    save_checkpoint(model, checkpoint)
    assert any(n.endswith("num_batches_tracked") for n in model.state_dict())
    assert isinstance(load_checkpoint(checkpoint), ARCP)
    assert export_weights.main(["--checkpoint", str(checkpoint), "--out", str(out), "--dtype", "bf16"]) == 0
    tensors, metadata = read_safetensors(out)
    assert json.loads(metadata["config"]) == config.to_dict()
    assert tensors.keys() == model.weights().keys()
    assert all(torch.equal(tensors[n], t.bfloat16()) for n, t in model.weights().items())


def test_cli_reports_a_bad_arcp_config(tmp_path, capsys):
    out = tmp_path / "w.safetensors"
    code = export_weights.main(["--config", str(write_config(tmp_path, {**BASE, "attenet": ATTENET_TINY})),
                                "--seed", "1", "--out", str(out)])
    assert code == 2 and not out.exists()
    assert "'tcnn'" in capsys.readouterr().err


# --------------------------------------------------------------------------
# goldens


@pytest.mark.parametrize("case", CASES, ids=lambda case: case.name)
def test_committed_goldens_match_the_reference(case):
    weights_path = GOLDEN / f"{case.name}.safetensors"
    weights, metadata = read_safetensors(weights_path)
    config = ARCPConfig.from_json(metadata["config"])
    assert config == case.build_config()
    assert weights_path.stat().st_size < export_weights.ARCP_SIZE_LIMIT
    expected = stored_weights(export_weights.random_model(config, case.seed), case.dtype)
    assert set(weights) == set(expected)
    assert all(torch.equal(weights[n], expected[n]) for n in weights)

    io, io_metadata = read_safetensors(GOLDEN / f"{case.name}.io.safetensors")
    assert io_metadata == {"case": case.name, "seed": str(case.seed), "weights": f"{case.name}.safetensors"}
    inputs = {n: io[n] for n in ("window", "mask", "image") if n in io}
    assert io["p_cross"].shape == (export_weights.ARCP_BATCH,)
    outputs = arcp_reference_outputs(config, weights, inputs)
    assert set(io) == set(inputs) | set(outputs)
    for name, tensor in outputs.items():
        torch.testing.assert_close(io[name], tensor, rtol=1e-6, atol=1e-7)
    # One Cross and one Don't cross in every batch, neither saturated.
    p = sorted(io["p_cross"].tolist())
    assert 0.05 < p[0] < config.threshold <= p[1] < 0.95, p


@pytest.mark.parametrize("case", CASES, ids=lambda case: case.name)
def test_a_float32_forward_meets_the_spec_tolerance(case):
    model = load_weights(GOLDEN / f"{case.name}.safetensors")
    io, _ = read_safetensors(GOLDEN / f"{case.name}.io.safetensors")
    with torch.no_grad():
        got = model(**{n: io[n] for n in ("window", "mask", "image") if n in io}, trace=True)
    for name, tensor in got.items():
        bound = 1e-4 * io[name].abs().clamp_min(1.0)
        assert ((tensor - io[name]).abs() <= 0.1 * bound).all(), name


def test_golden_scenes_hold_the_mask_cases_and_garbage():
    config = CASES[0].build_config()
    window, mask = random_scene(np.random.default_rng(CASES[0].seed), 2, config.tcnn.n_max, config.tcnn.t_obs,
                                config.tcnn.profile)
    io, _ = read_safetensors(GOLDEN / f"{CASES[0].name}.io.safetensors")
    assert np.array_equal(io["window"].numpy(), window) and np.array_equal(io["mask"].numpy(), mask)
    assert (mask.sum(axis=-1) == 0).any() and (np.abs(window[mask == 0]) > 400).all()


def run_golden_arcp(out_dir: Path) -> dict[str, bytes]:
    subprocess.run(
        [sys.executable, str(TOOLS / "export_weights.py"), "--golden-arcp", "--out-dir", str(out_dir)],
        check=True, capture_output=True,
    )
    return {p.name: p.read_bytes() for p in sorted(out_dir.iterdir())}


def test_golden_arcp_generation_is_byte_deterministic(tmp_path):
    first = run_golden_arcp(tmp_path / "a")
    second = run_golden_arcp(tmp_path / "b")
    expected = {f"{case.name}{suffix}" for case in CASES for suffix in (".safetensors", ".io.safetensors")}
    assert set(first) == expected
    assert first == second
    for name in expected:
        if not name.endswith(".io.safetensors"):
            assert first[name] == (GOLDEN / name).read_bytes(), name  # weights: the very bytes


@pytest.mark.parametrize("case", CASES, ids=lambda case: case.name)
def test_golden_io_follows_from_a_numpy_fusion(case):
    """The fusion written out in numpy from the SPEC, fed the golden's own G and F5 (float64)."""
    weights, metadata = read_safetensors(GOLDEN / f"{case.name}.safetensors")
    config = ARCPConfig.from_json(metadata["config"])
    io, _ = read_safetensors(GOLDEN / f"{case.name}.io.safetensors")
    w = {n: t.double().numpy() for n, t in weights.items()}
    x = {n: t.double().numpy() for n, t in io.items()}
    elu = lambda v: np.where(v > 0, v, np.expm1(np.minimum(v, 0)))  # noqa: E731
    close = lambda got, want: np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)  # noqa: E731
    batch, (h, wd) = export_weights.ARCP_BATCH, config.grid
    maps = []
    if config.uses_image:
        maps.append(x["attenet.features"])
    if config.uses_motion:
        tc = config.tcnn
        if tc.origin == "robot":  # then G is the caller-frame output scaled back, weighted by p_valid
            s, p = tc.input_scale, x["tcnn.p_valid"][..., None]
            g = np.concatenate([x["tcnn.mean"] * s, x["tcnn.sigma"] * s, x["tcnn.rho"][..., None]], axis=-1) * p
            close(x["trace.g"], g.reshape(batch, -1))
        m = elu(x["trace.g"] @ w["fusion.motion.weight"].T + w["fusion.motion.bias"])
        close(x["trace.m"], m.reshape(batch, h, wd, config.motion_channels))  # (h, w, c)
        maps.append(x["trace.m"])
    f_map = np.concatenate(maps, axis=-1)
    f = f_map.mean(axis=(1, 2)) if config.fusion_pool == "avg" else f_map.reshape(batch, -1)
    close(x["trace.f"], f)
    close(x["trace.fc1"], elu(x["trace.f"] @ w["fusion.fc1.weight"].T + w["fusion.fc1.bias"]))
    logits = x["trace.fc1"] @ w["fusion.fc2.weight"].T + w["fusion.fc2.bias"]
    close(x["logits"], logits)
    probs = np.exp(logits - logits.max(axis=-1, keepdims=True))
    probs /= probs.sum(axis=-1, keepdims=True)
    close(x["probs"], probs)
    close(x["p_cross"], probs[:, 0])
