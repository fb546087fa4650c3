"""AtteNet reference: config, weight names, layouts, a second numpy forward, export and goldens."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import export_weights
from streetcross_ref import ConfigError, IATCNNConfig, read_safetensors
from streetcross_ref.attenet import AtteNet, Stem, elu, random_attenet
from streetcross_ref.config import AtteNetConfig, config_from_dict, config_from_json
from streetcross_ref.files import (
    attenet_reference_outputs,
    load_checkpoint,
    load_state,
    load_weights,
    save_checkpoint,
    stored_weights,
)

TOOLS = Path(__file__).resolve().parent.parent
GOLDEN = TOOLS.parent / "tests" / "golden"
REQUIRED = {"format_version": 1, "network": "attenet"}
DEFAULTS = {
    "width": 1.0,
    "units": [3, 4, 6, 3],
    "se_reduction": 16,
    "resize": 256,
    "size": 224,
    "mean": [0.485, 0.456, 0.406],
    "std": [0.229, 0.224, 0.225],
    "bn_eps": 1e-5,
    "classes": ["off", "red", "green", "yellow"],
    "trained_on": "",
}
SPEC_KEYS = ["format_version", "network", "width", "units", "se_reduction", "resize", "size", "mean", "std",
             "bn_eps", "classes", "trained_on"]
TINY = {**REQUIRED, "width": 0.125, "units": [1, 1, 1, 1], "resize": 36, "size": 32}
DEEP = AtteNetConfig(width=0.25, units=(2, 1, 2, 1), se_reduction=8, resize=80, size=72, classes=("red", "green", "yellow"))
CASES = [case.name for case in export_weights.ATTENET_CASES]


def image_batch(config: AtteNetConfig, batch: int = 2, seed: int = 0) -> torch.Tensor:
    return torch.from_numpy(export_weights.random_image(np.random.default_rng(seed), batch, config))


# --------------------------------------------------------------------------
# config


def test_defaults_are_filled_and_written_explicitly():
    config = AtteNetConfig.from_dict(REQUIRED)
    assert config.to_dict() == {**REQUIRED, **DEFAULTS}
    assert list(config.to_dict()) == SPEC_KEYS
    assert AtteNetConfig() == config


@pytest.mark.parametrize(
    "overrides",
    [{}, {"width": 0.25, "units": [2, 1, 2, 1], "se_reduction": 8, "classes": ["red", "green", "yellow"]},
     {"mean": [0, 0.5, 1], "std": [1, 1, 1], "bn_eps": 1e-3, "resize": 64, "size": 64, "trained_on": "lisa"}],
)
def test_json_round_trip(overrides):
    config = AtteNetConfig.from_dict({**REQUIRED, **overrides})
    assert AtteNetConfig.from_json(config.to_json()) == config
    assert config_from_json(config.to_json()) == config
    assert json.loads(config.to_json()) == config.to_dict()


def test_integer_numbers_are_accepted_as_floats():
    config = AtteNetConfig.from_dict({**REQUIRED, "width": 1, "mean": [0, 0, 1], "std": [1, 1, 1]})
    assert isinstance(config.width, float) and all(isinstance(v, float) for v in config.mean + config.std)


@pytest.mark.parametrize(
    "bad",
    [
        {"format_version": 2}, {"format_version": True}, {"network": "ia_tcnn"},
        {"width": 0.0}, {"width": -1.0}, {"width": float("inf")}, {"width": "1"}, {"width": True},
        {"width": 0.005},  # round(64 * 0.005) = 0 stem channels
        {"units": [3, 4, 6]}, {"units": [3, 4, 6, 0]}, {"units": [3, 4, 6, 3.0]}, {"units": [True, 1, 1, 1]},
        {"units": "3463"}, {"se_reduction": 0}, {"size": 0}, {"resize": 200}, {"resize": 64.0},
        {"mean": [0.5, 0.5]}, {"mean": [0.5, 0.5, float("nan")]}, {"mean": "imagenet"},
        {"std": [0.2, 0.0, 0.2]}, {"std": [0.2, -0.2, 0.2]}, {"bn_eps": 0.0}, {"bn_eps": -1e-5},
        {"classes": ["off"]}, {"classes": [f"c{i}" for i in range(17)]}, {"classes": ["red", "red"]},
        {"classes": [1, 2]}, {"classes": ["", "red"]}, {"classes": "red"}, {"trained_on": 3},
        {"dropout": 0.5},
    ],
)
def test_invalid_values_are_rejected(bad):
    with pytest.raises(ConfigError):
        AtteNetConfig.from_dict({**REQUIRED, **bad})


def test_every_problem_is_reported_in_one_error():
    with pytest.raises(ConfigError) as error:
        AtteNetConfig.from_dict({**REQUIRED, "dropout": 0.5, "width": 0.0, "classes": ["a"], "resize": 100})
    message = str(error.value)
    for word in ("dropout", "width", "classes", "resize"):
        assert word in message


def test_sixteen_classes_and_two_classes_are_allowed():
    assert AtteNetConfig(classes=tuple(f"c{i}" for i in range(16))).num_classes == 16
    assert AtteNetConfig(classes=("stop", "go")).num_classes == 2


def test_loader_dispatches_on_network():
    assert isinstance(config_from_dict(TINY), AtteNetConfig)
    ia = {"format_version": 1, "network": "ia_tcnn", "profile": "xy", "n_max": 2, "t_obs": 3, "t_pred": 2}
    assert isinstance(config_from_dict(ia), IATCNNConfig)
    for bad in ({**TINY, "network": "arcp"}, {"format_version": 1}, {**TINY, "network": ["attenet"]}, [TINY]):
        with pytest.raises(ConfigError):
            config_from_dict(bad)


def test_widths_round_half_away_from_zero():
    config = AtteNetConfig(width=2.5 / 64, size=32, resize=32)  # 64w = 2.5: Python's round would give 2
    assert config.stem_channels == 3
    assert [config.planes(s) for s in range(4)] == [3, 5, 10, 20]
    assert AtteNet(config).stem.conv.weight.shape == (3, 3, 7, 7)


# --------------------------------------------------------------------------
# names and shapes


def expected_weights(config: AtteNetConfig) -> dict[str, tuple[int, ...]]:
    """The names and shapes of SPEC section 4, written out independently of the model."""
    w = config.width

    def rnd(x: float) -> int:
        return int(np.floor(x + 0.5))

    def bn(prefix: str, c: int) -> dict:
        return {f"{prefix}.{k}": (c,) for k in ("weight", "bias", "running_mean", "running_var")}

    stem = rnd(64 * w)
    shapes = {"stem.conv.weight": (stem, 3, 7, 7), **bn("stem.bn", stem)}
    c_in = stem
    for s, count in enumerate(config.units):
        p = rnd(64 * 2**s * w)
        h = max(1, 4 * p // config.se_reduction)
        for u in range(count):
            pre = f"stages.{s}.{u}"
            shapes |= bn(f"{pre}.bn1", c_in) | bn(f"{pre}.bn2", p) | bn(f"{pre}.bn3", p)
            shapes[f"{pre}.conv1.weight"] = (p, c_in, 1, 1)
            shapes[f"{pre}.conv2.weight"] = (p, p, 3, 3)
            shapes[f"{pre}.conv3.weight"] = (4 * p, p, 1, 1)
            shapes[f"{pre}.se.fc1.weight"] = (h, 4 * p, 1, 1)
            shapes[f"{pre}.se.fc1.bias"] = (h,)
            shapes[f"{pre}.se.fc2.weight"] = (4 * p, h, 1, 1)
            shapes[f"{pre}.se.fc2.bias"] = (4 * p,)
            if u == 0:  # the first unit of every stage changes the channels (or the stride)
                shapes[f"{pre}.shortcut.weight"] = (4 * p, c_in, 1, 1)
            c_in = 4 * p
    shapes |= bn("bn_final", c_in)
    shapes["fc.weight"] = (len(config.classes), c_in)
    shapes["fc.bias"] = (len(config.classes),)
    return shapes


@pytest.mark.parametrize(
    "config",
    [AtteNetConfig.from_dict(TINY), DEEP, AtteNetConfig()],
    ids=["units_1111", "units_2121", "default"],
)
def test_weight_names_and_shapes_follow_the_spec(config):
    model = AtteNet(config)
    got = {name: tuple(t.shape) for name, t in stored_weights(model, "f32").items()}
    assert got == expected_weights(config)
    assert not any("num_batches_tracked" in name for name in got)


def test_se_shapes_of_the_spec_example():
    """SPEC: se.fc1 is [4p/16, 4p, 1, 1] at the default reduction (width 1, stage 3: 4p = 2048)."""
    weights = AtteNet(AtteNetConfig()).weights()
    assert weights["stages.3.0.se.fc1.weight"].shape == (128, 2048, 1, 1)
    assert weights["stages.0.2.se.fc2.weight"].shape == (256, 16, 1, 1)
    deep = AtteNet(DEEP).weights()  # se_reduction 8: 4p / 8
    assert deep["stages.0.1.se.fc1.weight"].shape == (8, 64, 1, 1)


def test_shortcut_exactly_for_projection_units():
    model = AtteNet(DEEP)
    projections = {f"{s}.{u}" for s, stage in enumerate(model.stages) for u, unit in enumerate(stage)
                   if unit.shortcut is not None}
    assert projections == {"0.0", "1.0", "2.0", "3.0"}
    assert {(s, u, st) for s, u, _, _, st in DEEP.unit_specs()} == {
        (0, 0, 1), (0, 1, 1), (1, 0, 2), (2, 0, 2), (2, 1, 1), (3, 0, 2)
    }
    assert model.stages[1][0].conv2.stride == (2, 2) and model.stages[1][0].conv1.stride == (1, 1)
    assert model.stages[1][0].shortcut.stride == (2, 2)


# --------------------------------------------------------------------------
# forward semantics


def test_nhwc_outputs_are_the_nchw_maps_permuted():
    model = random_attenet(DEEP, 7).double()
    image = image_batch(DEEP).double()
    with torch.no_grad():
        out = model(image, trace=True)
        x = model.stem(image.permute(0, 3, 1, 2))
        assert torch.equal(out["trace.stem"], x.permute(0, 2, 3, 1))
        for s, stage in enumerate(model.stages):
            for u, unit in enumerate(stage):
                x = unit(x)
                assert torch.equal(out[f"trace.stages.{s}.{u}"], x.permute(0, 2, 3, 1))
        f5 = elu(model.bn_final(x))
    assert out["features"].shape == (2, 3, 3, 512)
    assert torch.equal(out["features"], f5.permute(0, 2, 3, 1))
    assert torch.equal(out["trace.f5"], out["features"])
    torch.testing.assert_close(out["trace.pool"], f5.mean(dim=(2, 3)), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(out["logits"], model.fc(out["trace.pool"]), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(out["probs"], torch.softmax(out["logits"], -1), rtol=1e-12, atol=1e-12)
    spatial = [out[f"trace.stages.{s}.0"].shape[1] for s in range(4)]
    assert [out["trace.stem"].shape[1], *spatial] == [18, 18, 9, 5, 3]
    assert DEEP.feature_size() == 3


def test_inference_batch_norm_makes_elements_independent():
    model = random_attenet(DEEP, 3).double()
    image = image_batch(DEEP, 3).double()
    with torch.no_grad():
        together = model(image)["logits"]
        alone = torch.cat([model(image[i : i + 1])["logits"] for i in range(3)])
    torch.testing.assert_close(together, alone, rtol=1e-12, atol=1e-12)


def test_dropout_only_in_training():
    model = random_attenet(DEEP, 3)
    image = image_batch(DEEP)
    with torch.no_grad():
        first, second = model(image)["logits"], model(image)["logits"]
        assert torch.equal(first, second)
        model.train()
        torch.manual_seed(0)
        trained = model(image)
    assert not torch.equal(trained["logits"], first)


def test_max_pool_pads_with_minus_infinity():
    """Every ELU output at the border is negative: zero padding would give 0 there."""
    stem = Stem(4, 1e-5).eval()
    with torch.no_grad():
        stem.conv.weight.zero_()
        stem.bn.bias.fill_(-1.0)  # elu(-1) = -0.632...
        out = stem(torch.zeros(1, 3, 16, 16))
    torch.testing.assert_close(out, torch.full_like(out, float(elu(torch.tensor(-1.0)))))


def test_random_init_keeps_activations_order_one_through_the_depth():
    """The default unit counts (16 units) at a small width: no trace vanishes or explodes."""
    config = AtteNetConfig(width=0.125, size=64, resize=72)
    with torch.no_grad():
        out = random_attenet(config, 5)(image_batch(config), trace=True)
    for name, tensor in out.items():
        if name.startswith("trace.") or name == "features":
            assert 0.1 < tensor.std().item() < 10 and tensor.abs().max().item() < 100, name


def test_bn_parameters_are_randomised():
    weights = random_attenet(DEEP, 1).weights()
    for suffix, lo, hi in (("weight", 0.5, 1.5), ("bias", -0.2, 0.2), ("running_mean", -0.2, 0.2),
                           ("running_var", 0.5, 1.5)):
        values = torch.cat([t for n, t in weights.items() if (".bn" in n or n.startswith("bn_")) and n.endswith(suffix)])
        assert lo <= values.min() and values.max() <= hi and values.std() > 0.1, suffix


# --------------------------------------------------------------------------
# a second forward, from SPEC section 2, in numpy NHWC


def np_conv(x, w, stride=1, pad=0, bias=None):
    """x [B, H, W, C] NHWC, w [O, I, kh, kw] (PyTorch layout) -> [B, H', W', O]."""
    _, h, wd, _ = x.shape
    kh, kw = w.shape[2:]
    xp = np.pad(x, ((0, 0), (pad, pad), (pad, pad), (0, 0)))
    oh, ow = (h + 2 * pad - kh) // stride + 1, (wd + 2 * pad - kw) // stride + 1
    out = np.zeros((x.shape[0], oh, ow, w.shape[0]))
    for i in range(kh):
        for j in range(kw):
            out += xp[:, i : i + stride * (oh - 1) + 1 : stride, j : j + stride * (ow - 1) + 1 : stride] @ w[:, :, i, j].T
    return out if bias is None else out + bias


def np_max_pool(x):
    xp = np.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)), constant_values=-np.inf)
    oh, ow = (x.shape[1] - 1) // 2 + 1, (x.shape[2] - 1) // 2 + 1
    return np.max([xp[:, i : i + 2 * (oh - 1) + 1 : 2, j : j + 2 * (ow - 1) + 1 : 2]
                   for i in range(3) for j in range(3)], axis=0)


def np_elu(x):
    return np.where(x > 0, x, np.expm1(np.minimum(x, 0)))


def spec_forward(config: AtteNetConfig, w: dict, image: np.ndarray) -> dict:
    def bn(name, x):
        scale = w[f"{name}.weight"] / np.sqrt(w[f"{name}.running_var"] + config.bn_eps)
        return (x - w[f"{name}.running_mean"]) * scale + w[f"{name}.bias"]

    out = {}
    x = np_max_pool(np_elu(bn("stem.bn", np_conv(image, w["stem.conv.weight"], 2, 3))))
    out["trace.stem"] = x
    for s, u, c_in, p, stride in config.unit_specs():
        pre = f"stages.{s}.{u}"
        a = np_elu(bn(f"{pre}.bn1", x))
        shortcut = np_conv(a, w[f"{pre}.shortcut.weight"], stride) if f"{pre}.shortcut.weight" in w else x
        r = np_conv(a, w[f"{pre}.conv1.weight"])
        r = np_conv(np_elu(bn(f"{pre}.bn2", r)), w[f"{pre}.conv2.weight"], stride, 1)
        r = np_conv(np_elu(bn(f"{pre}.bn3", r)), w[f"{pre}.conv3.weight"])
        z = r.mean(axis=(1, 2), keepdims=True)
        z = np_elu(np_conv(z, w[f"{pre}.se.fc1.weight"], bias=w[f"{pre}.se.fc1.bias"]))
        z = 1 / (1 + np.exp(-np_conv(z, w[f"{pre}.se.fc2.weight"], bias=w[f"{pre}.se.fc2.bias"])))
        x = shortcut + r * z
        out[f"trace.{pre}"] = x
    f5 = np_elu(bn("bn_final", x))
    pool = f5.mean(axis=(1, 2))
    logits = pool @ w["fc.weight"].T + w["fc.bias"]
    e = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return {**out, "trace.f5": f5, "features": f5, "trace.pool": pool, "logits": logits,
            "probs": e / e.sum(axis=-1, keepdims=True)}


@pytest.mark.parametrize("case", CASES)
def test_golden_matches_a_numpy_forward_written_from_the_spec(case):
    weights, metadata = read_safetensors(GOLDEN / f"{case}.safetensors")
    config = AtteNetConfig.from_json(metadata["config"])
    io, _ = read_safetensors(GOLDEN / f"{case}.io.safetensors")
    w = {name: t.double().numpy() for name, t in weights.items()}
    want = spec_forward(config, w, io["image"].double().numpy())
    assert set(want) | {"image"} == set(io)
    for name, tensor in want.items():
        got = io[name].double().numpy()
        assert got.shape == tensor.shape, name
        assert np.all(np.abs(got - tensor) <= 1e-6 * np.maximum(1, np.abs(tensor))), name


# --------------------------------------------------------------------------
# export and goldens


def write_config(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "attenet.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("dtype,torch_dtype", [("f32", torch.float32), ("bf16", torch.bfloat16)])
def test_config_export_round_trip(tmp_path, dtype, torch_dtype):
    weights_path, io_path = tmp_path / "a.safetensors", tmp_path / "a.io.safetensors"
    code = export_weights.main([
        "--config", str(write_config(tmp_path, TINY)), "--seed", "4", "--out", str(weights_path),
        "--dtype", dtype, "--example-out", str(io_path), "--batch", "2", "--example-seed", "6",
    ])
    assert code == 0
    config = AtteNetConfig.from_dict(TINY)
    tensors, metadata = read_safetensors(weights_path)
    expected = random_attenet(config, 4).weights()
    assert set(tensors) == set(expected) == set(expected_weights(config))
    for name, tensor in tensors.items():
        assert tensor.dtype == torch_dtype and torch.equal(tensor, expected[name].to(torch_dtype)), name
    assert metadata == {"config": config.to_json()}
    model = load_weights(weights_path)
    assert isinstance(model, AtteNet) and not model.training and model.config == config

    io, io_metadata = read_safetensors(io_path)
    assert io_metadata == {"case": "a", "seed": "6", "weights": "a.safetensors"}
    assert io["image"].shape == (2, 32, 32, 3) and io["logits"].shape == (2, 4)
    assert io["features"].shape == (2, 1, 1, 256) and io["trace.pool"].shape == (2, 256)
    again = attenet_reference_outputs(config, tensors, io["image"])
    assert set(io) == {"image", *again}
    for name, tensor in again.items():
        assert torch.equal(io[name], tensor), name


def test_checkpoint_export_drops_num_batches_tracked(tmp_path):
    model = random_attenet(AtteNetConfig.from_dict(TINY), 2)
    checkpoint, out = tmp_path / "m.pt", tmp_path / "m.safetensors"
    save_checkpoint(model, checkpoint)
    assert any(name.endswith("num_batches_tracked") for name in model.state_dict())
    assert isinstance(load_checkpoint(checkpoint), AtteNet)
    assert export_weights.main(["--checkpoint", str(checkpoint), "--out", str(out)]) == 0
    tensors, _ = read_safetensors(out)
    assert tensors.keys() == model.weights().keys()
    assert all(torch.equal(tensors[n], t) for n, t in model.weights().items())


def test_loading_accepts_num_batches_tracked_and_refuses_missing_tensors():
    config = AtteNetConfig.from_dict(TINY)
    source = random_attenet(config, 2)
    target = load_state(AtteNet(config), source.state_dict())  # with num_batches_tracked
    assert all(torch.equal(target.weights()[n], t) for n, t in source.weights().items())
    missing = {n: t for n, t in source.weights().items() if n != "stages.1.0.shortcut.weight"}
    with pytest.raises(RuntimeError, match="shortcut"):
        load_state(AtteNet(config), missing)


def test_cli_reports_a_bad_attenet_config(tmp_path, capsys):
    out = tmp_path / "w.safetensors"
    code = export_weights.main(["--config", str(write_config(tmp_path, {**TINY, "units": [1, 1, 1]})),
                                "--seed", "1", "--out", str(out)])
    assert code == 2 and not out.exists()
    assert "units" in capsys.readouterr().err


@pytest.mark.parametrize("case", export_weights.ATTENET_CASES, ids=lambda case: case.name)
def test_committed_goldens_match_the_reference(case):
    weights, metadata = read_safetensors(GOLDEN / f"{case.name}.safetensors")
    config = AtteNetConfig.from_json(metadata["config"])
    assert config == case.build_config()
    expected = stored_weights(export_weights.random_model(config, case.seed), case.dtype)
    assert set(weights) == set(expected)
    assert all(torch.equal(weights[name], expected[name]) for name in weights)
    assert (GOLDEN / f"{case.name}.safetensors").stat().st_size < export_weights.ATTENET_SIZE_LIMIT

    io, io_metadata = read_safetensors(GOLDEN / f"{case.name}.io.safetensors")
    assert io_metadata == {"case": case.name, "seed": str(case.seed), "weights": f"{case.name}.safetensors"}
    assert io["image"].shape == (export_weights.ATTENET_BATCH, config.size, config.size, 3)
    outputs = attenet_reference_outputs(config, weights, io["image"])
    assert set(io) == {"image", *outputs}
    for name, tensor in outputs.items():
        torch.testing.assert_close(io[name], tensor, rtol=1e-6, atol=1e-7)
        if name.startswith("trace.") or name == "features":
            assert 0.1 < tensor.std().item() < 10, name


@pytest.mark.parametrize("case", CASES)
def test_a_float32_forward_meets_the_spec_tolerance(case):
    model = load_weights(GOLDEN / f"{case}.safetensors")
    io, _ = read_safetensors(GOLDEN / f"{case}.io.safetensors")
    with torch.no_grad():
        got = model(io["image"], trace=True)
    for name, tensor in got.items():
        bound = 1e-4 * io[name].abs().clamp_min(1.0)
        assert ((tensor - io[name]).abs() <= 0.1 * bound).all(), name


def run_golden_attenet(out_dir: Path) -> dict[str, bytes]:
    subprocess.run(
        [sys.executable, str(TOOLS / "export_weights.py"), "--golden-attenet", "--out-dir", str(out_dir)],
        check=True, capture_output=True,
    )
    return {str(p.relative_to(out_dir)): p.read_bytes() for p in sorted(out_dir.rglob("*")) if p.is_file()}


@pytest.mark.skipif(not (export_weights.default_data_root() / "traffic_lights").exists(),
                    reason="traffic-light data not available")
def test_golden_attenet_generation_is_byte_deterministic(tmp_path):
    first = run_golden_attenet(tmp_path / "a")
    second = run_golden_attenet(tmp_path / "b")
    expected = {f"{case}{suffix}" for case in CASES for suffix in (".safetensors", ".io.safetensors")}
    expected |= {f"preprocess_{name}.safetensors" for name, _, _ in export_weights.PREPROCESS_CASES}
    expected |= {f"preprocess_{name}.safetensors" for name, _, _ in export_weights.PAD_CASES}
    expected |= {f"images/{name}" for name in export_weights.synthetic_images()}
    assert set(first) == expected
    assert first == second
    for name in expected - {n for n in expected if n.startswith("images/")}:
        committed = (GOLDEN / name).read_bytes()
        if name.startswith("preprocess_") or not name.endswith(".io.safetensors"):
            assert first[name] == committed, name  # weights and preprocessing: the very bytes
