"""compare_runtimes.py: statistics, table building, speed-up arithmetic, and a tiny IA-TCNN through ONNX."""

import json

import numpy as np
import pytest
import torch

import compare_runtimes as cr
from streetcross_ref import IATCNN, IATCNNConfig


def timing(median, p90=None):
    return {"median_ms": median, "p90_ms": p90 if p90 is not None else median * 1.1}


def test_percentile_and_summary():
    times = [float(x) for x in range(1, 11)]  # 1..10
    s = cr.summarise(list(reversed(times)))
    assert s["median_ms"] == 5.5
    assert s["p90_ms"] == pytest.approx(9.1)  # linear: 1 + 0.9 * 9
    assert s["iters"] == 10
    assert cr.percentile([2.0], 90) == 2.0


def test_combine_rounds_takes_median_of_round_figures():
    rounds = [timing(1.0, 2.0), timing(3.0, 9.0), timing(2.0, 4.0)]
    c = cr.combine_rounds(rounds)
    assert c["median_ms"] == 2.0 and c["p90_ms"] == 4.0 and c["rounds"] == 3


def test_speedup_and_best_fp32_peer():
    timings = {
        "pytorch": timing(3.0),
        "onnxruntime": timing(1.5),
        "openvino": timing(0.5),
        "openvino-default": timing(0.2),  # not an fp32 peer: never the best
        "engine": timing(0.25),
    }
    assert cr.best_peer(timings) == ("openvino", 0.5)
    assert cr.speedup(0.25, 0.5) == 2.0
    assert cr.speedup(None, 0.5) is None and cr.speedup(0.25, None) is None
    row = cr.build_row("ia_tcnn_xy", 1, 2, timings, {}, {"start": 0.5, "end": 0.7})
    assert row["best_fp32_peer"] == "openvino"
    assert row["engine_speedup"] == pytest.approx(2.0)
    assert "windows_per_s" not in row


def test_row_without_engine_or_some_peers():
    timings = {"pytorch": timing(4.0), "onnxruntime": None, "openvino": timing(2.0)}
    row = cr.build_row("attenet50", 1, 1, timings, {}, {"start": 1.0, "end": 1.0})
    assert row["best_fp32_peer"] == "openvino" and row["engine_speedup"] is None
    assert row["timings"]["engine"] is None
    table = cr.format_table([row])
    assert "n/a" in table and "openvino 2.000" in table
    json.dumps(row)  # the JSON report holds rows as they are


def test_batch_row_throughput_and_table():
    timings = {"openvino": timing(64 / 6.5), "engine": timing(64 / 13.0)}  # 6,500 and 13,000 windows/s
    checks = {"openvino": {"ok": True, "outputs": {}}, "engine": {"ok": False, "outputs": {}}}
    row = cr.build_row("ia_tcnn_xy_b64", 64, 2, timings, checks, {"start": 0.1, "end": 0.2})
    assert row["windows_per_s"]["openvino"] == pytest.approx(6500.0)
    assert row["windows_per_s"]["engine"] == pytest.approx(13000.0)
    assert row["engine_speedup"] == pytest.approx(2.0)
    table = cr.format_table([row])
    lines = table.splitlines()
    assert lines[0].startswith("network") and set(lines[1]) <= {"-", " "}
    assert "2.00x" in lines[2] and "!" in lines[2]  # the engine's outputs failed their check
    assert "windows/s" in table


def test_check_outputs_uses_relative_tolerance_above_one():
    want = {"a": np.array([1000.0, 0.5]), "b": np.array([0.0])}
    ok = cr.check_outputs({"a": np.array([1000.05, 0.50005]), "b": np.array([5e-5])}, want)
    assert ok["ok"] and ok["outputs"]["a"]["max_abs"] == pytest.approx(0.05)
    bad = cr.check_outputs({"a": np.array([1000.0, 0.5002]), "b": np.array([0.0])}, want)
    assert not bad["ok"] and not bad["outputs"]["a"]["ok"] and bad["outputs"]["b"]["ok"]
    missing = cr.check_outputs({"a": want["a"]}, want)
    assert not missing["ok"] and missing["outputs"]["b"]["problem"] == "missing"


def test_onehot_last_valid_equals_reference():
    from streetcross_ref.ia_tcnn import last_valid

    gen = torch.Generator().manual_seed(3)
    values = torch.randn(2, 4, 6, 5, generator=gen)
    valid = torch.rand(2, 4, 6, generator=gen) > 0.5
    valid[0, 1] = False  # a slot never seen
    assert torch.equal(cr._last_valid_onehot(values[..., :2], valid), last_valid(values[..., :2], valid))


@pytest.mark.parametrize("profile", ["xy", "pose"])
def test_tiny_ia_tcnn_onnx_matches_pytorch_in_onnxruntime(tmp_path, profile):
    ort = pytest.importorskip("onnxruntime", reason="onnxruntime is not installed (pip install -r tools/requirements-bench.txt)")
    pytest.importorskip("onnx", reason="onnx is not installed (pip install -r tools/requirements-bench.txt)")
    config = IATCNNConfig(profile=profile, n_max=3, t_obs=5, t_pred=4, filters=8, kernel=4)
    torch.manual_seed(7)
    model = IATCNN(config).eval()
    inputs = cr.random_inputs(config, 2, seed=11)
    wrapper = cr.make_wrapper(model, config)
    names_in, names_out = cr.input_names(config), cr.output_names(config)
    path = tmp_path / "tiny.onnx"
    cr.export_onnx(wrapper, inputs, names_in, names_out, path)
    with torch.inference_mode():
        want = dict(zip(names_out, (t.numpy() for t in wrapper(*(torch.from_numpy(inputs[n]) for n in names_in)))))
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = dict(zip(names_out, session.run(names_out, inputs)))
    check = cr.check_outputs(got, want)
    assert check["ok"], check
    assert [i.name for i in session.get_inputs()] == ["window", "mask"]
    assert got["mean"].shape == (2, 3, 4, 2 if profile == "xy" else 3)


def fake_engine(tmp_path, script: str):
    path = tmp_path / "streetcross"
    path.write_text("#!/bin/sh\n" + script + "\n")
    path.chmod(0o755)
    return path


def test_engine_bench_parses_its_json_line(tmp_path):
    line = '{"network":"ia_tcnn","batch":1,"threads":1,"isa":"avx2","iters":5,"median_ms":0.2,"p90_ms":0.25}'
    engine = fake_engine(tmp_path, f"echo 'timing...'; echo '{line}'")
    got = cr.run_engine_bench(engine, tmp_path, {"kind": "ia_tcnn", "batch": 1}, 1, 5)
    assert got == {"median_ms": 0.2, "p90_ms": 0.25, "iters": 5, "isa": "avx2"}


def test_engine_bench_keeps_the_conv_algorithms_and_passes_calibrate(tmp_path, monkeypatch):
    line = ('{"network":"ia_tcnn","batch":1,"threads":1,"isa":"avx2","iters":5,"median_ms":0.2,"p90_ms":0.25,'
            '"calibrated":true,"conv_algorithms":["direct","toom-cook-4"]}')
    # The fake engine prints the line only when --calibrate reached it.
    engine = fake_engine(tmp_path, f"case \"$*\" in *--calibrate*) echo '{line}';; *) exit 3;; esac")
    monkeypatch.setattr(cr, "_ENGINE_CALIBRATE", [True])
    got = cr.run_engine_bench(engine, tmp_path, {"kind": "ia_tcnn", "batch": 1}, 1, 5)
    assert got["conv_algorithms"] == ["direct", "toom-cook-4"]


def test_engine_without_bench_or_binary_is_a_clear_error(tmp_path):
    engine = fake_engine(tmp_path, "echo \"error: unknown command 'bench'\" >&2; exit 2")
    got = cr.run_engine_bench(engine, tmp_path, {"kind": "ia_tcnn", "batch": 1}, 1, 5)
    assert "unknown command 'bench'" in got["error"] and "exit 2" in got["error"]
    silent = cr.run_engine_bench(fake_engine(tmp_path, "exit 0"), tmp_path, {"kind": "arcp", "batch": 1}, 1, 5)
    assert "no JSON object" in silent["error"]
    missing = cr.run_engine_bench(tmp_path / "nowhere", tmp_path, {"kind": "arcp", "batch": 1}, 1, 5)
    assert "not found" in missing["error"]
    assert cr.run_engine_check(tmp_path / "nowhere", tmp_path, 1) is None


def test_engine_run_output_is_checked_against_the_reference(tmp_path):
    from streetcross_ref.files import write_safetensors

    want = {"p_cross": np.array([0.25], dtype=np.float32), "logits": np.array([[0.5, -0.5]], dtype=np.float32)}
    (tmp_path / "meta.json").write_text(json.dumps({"inputs": ["image"], "outputs": list(want)}))
    np.savez(tmp_path / "inputs.npz", image=np.zeros((1, 2, 2, 3), dtype=np.float32))
    np.savez(tmp_path / "reference.npz", **want)
    canned = tmp_path / "canned.safetensors"
    write_safetensors(canned, {"p_cross": torch.tensor([0.25]), "logits": torch.tensor([[0.5, -0.4]]),
                               "tcnn.mean": torch.zeros(1)}, {})
    engine = fake_engine(tmp_path, f'while [ "$1" != --output ]; do shift; done; cp {canned} "$2"')
    check = cr.run_engine_check(engine, tmp_path, 2)
    assert not check["ok"] and check["outputs"]["p_cross"]["ok"]
    assert check["outputs"]["logits"]["max_abs"] == pytest.approx(0.1, rel=1e-5)


def test_cnn_networks_take_their_own_call_count():
    args = cr.parse_args(["--iters", "200"])
    assert (args.iters, args.cnn_iters, args.warmup) == (200, 60, None)
    args = cr.parse_args(["--iters", "50", "--cnn-iters", "7", "--warmup", "3"])
    assert (args.iters, args.cnn_iters, args.warmup) == (50, 7, 3)
    with pytest.raises(SystemExit):
        cr.parse_args(["--cnn-iters", "0"])
