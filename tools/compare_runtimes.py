#!/usr/bin/env python3
"""Time the streetcross engine against PyTorch, ONNX Runtime and OpenVINO on the same CPU.

For each network of issue 6's table (SPEC configs, seeded random weights) this
builds the model from the PyTorch reference, writes its f32 weight file for the
engine (what ``export_weights.py --config C --seed S`` writes) and an ONNX file
(opset 17, of a wrapper around the reference's public forward: same inputs,
same layout, the main outputs), then times every runtime at every thread count,
each run in a fresh process, runtimes alternated round-robin (and the order
rotated every round) so slow drift of the machine hits all of them alike:

  pytorch           eager, torch.set_num_threads(T), torch.inference_mode
  onnxruntime       intra_op_num_threads=T, inter_op_num_threads=1, ORT_ENABLE_ALL
  openvino          INFERENCE_NUM_THREADS=T, INFERENCE_PRECISION_HINT=f32
  openvino-default  INFERENCE_NUM_THREADS=T, its default precision (bf16 on CPUs
                    with AMX / AVX-512 BF16: not an fp32 peer, shown for reference)
  engine            streetcross bench --network ... --weights W --batch B --threads T --iters N --json

Each runtime is warmed up, then N calls are timed (``--iters`` for IA-TCNN,
``--cnn-iters`` for AtteNet and ARCP, whose calls are ~100x longer); a round gives a median and a
p90 (ms), and the figures reported are the medians over the rounds of those.
Every runtime's outputs on the same input are checked against PyTorch
(max abs error per output, tolerance 1e-4*max(1,|want|)); the engine's through
``streetcross run --weights W --input X --output Y``.

Peers: pip install -r tools/requirements-bench.txt (into tools/.venv).

Usage:
  compare_runtimes.py [--networks ia_tcnn_xy,ia_tcnn_pose,ia_tcnn_xy_b64,attenet50,arcp,shipped_ia_tcnn_agent,shipped_attenet,shipped_arcp]
                      [--isa native|avx2|avx512]
                      [--threads 1,2] [--iters N] [--cnn-iters N] [--rounds R] [--json out.json]
                      [--engine target/release/streetcross] [--workdir DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

TOOLS = Path(__file__).resolve().parent
REPO = TOOLS.parent
if str(TOOLS) not in sys.path:
    sys.path.insert(0, str(TOOLS))

TOLERANCE = 1e-4  # SPEC: |got - want| <= tol * max(1, |want|)
PEERS = ("pytorch", "onnxruntime", "openvino", "openvino-default")
FP32_PEERS = ("pytorch", "onnxruntime", "openvino")  # openvino-default may run in bf16
RUNTIMES = (*PEERS, "engine")
RESULT_MARK = "COMPARE_RUNTIMES_RESULT "


@dataclass(frozen=True)
class Network:
    name: str
    kind: str  # the engine's --network: ia_tcnn, attenet, arcp
    batch: int
    description: str
    seed: int = 1
    input_seed: int = 0
    weights: str | None = None  # a shipped file (repo-relative) instead of seeded random weights
    n_max: int | None = None  # with weights: the IA-TCNN's slots (agent frame: any count)
    valid: int | None = None  # only the first `valid` slots of each window hold an agent

    def shipped_model(self):
        """The shipped file's model, with ``n_max`` replaced when given (agent frame only)."""
        from dataclasses import replace

        from streetcross_ref.config import ARCPConfig
        from streetcross_ref.files import load_weights

        model = load_weights(REPO / self.weights).eval()
        if self.n_max is None:
            return model
        config = model.config
        tcnn = config.tcnn if isinstance(config, ARCPConfig) else config
        if tcnn.frame != "agent":
            raise ValueError(f"{self.name}: n_max can be changed only for an agent-frame IA-TCNN")
        tcnn = replace(tcnn, n_max=self.n_max)
        config = replace(config, tcnn=tcnn) if isinstance(config, ARCPConfig) else tcnn
        resized = type(model)(config).eval()
        resized.load_state_dict(model.state_dict())
        return resized

    def config(self):
        from streetcross_ref.config import ARCPConfig, AtteNetConfig, IATCNNConfig

        if self.weights is not None:
            return self.shipped_model().config
        trained_on = f"random init, seed {self.seed}"
        xy = dict(profile="xy", n_max=64, t_obs=8, t_pred=12)
        pose = dict(profile="pose", n_max=40, t_obs=25, t_pred=25)
        if self.name in ("ia_tcnn_xy", "ia_tcnn_xy_b64"):
            return IATCNNConfig(**xy, trained_on=trained_on)
        if self.name == "ia_tcnn_pose":
            return IATCNNConfig(**pose, trained_on=trained_on)
        if self.name == "attenet50":
            return AtteNetConfig(trained_on=trained_on)
        if self.name == "arcp":
            return ARCPConfig(
                tcnn=IATCNNConfig(**pose, trained_on=trained_on),
                attenet=AtteNetConfig(trained_on=trained_on),
                modalities=("image", "motion"),
                fusion_pool="avg",
                trained_on=trained_on,
            )
        raise ValueError(self.name)


NETWORKS = {
    n.name: n
    for n in (
        Network("ia_tcnn_xy", "ia_tcnn", 1, "IA-TCNN xy, N_max 64, T_obs 8, T_pred 12"),
        Network("ia_tcnn_pose", "ia_tcnn", 1, "IA-TCNN pose, N_max 40, T_obs 25, T_pred 25"),
        Network("ia_tcnn_xy_b64", "ia_tcnn", 64, "same xy net, batch 64"),
        Network("attenet50", "attenet", 1, "AtteNet-50, 224x224"),
        Network("arcp", "arcp", 1, "ARCP, AtteNet-50 + IA-TCNN pose, avg pool"),
        # The shipped models at the robot's case (issue 19): one window, one crop.
        Network("shipped_ia_tcnn_agent", "ia_tcnn", 1,
                "shipped IA-TCNN (weights/crossing), agent frame K 7, 64 slots, 30 agents",
                weights="weights/crossing/ia_tcnn.safetensors", n_max=64, valid=30),
        Network("shipped_attenet", "attenet", 1, "shipped light AtteNet (width 0.25), one 64x64 crop",
                weights="weights/attenet/lights.safetensors"),
        Network("shipped_arcp", "arcp", 1,
                "shipped ARCP(TLR+MP) (weights/crossing), 64x64 crop + 80-slot window, 30 agents",
                weights="weights/crossing/arcp.safetensors", valid=30),
    )
}


# --------------------------------------------------------------------------
# Model, wrapper, files


def input_names(config) -> list[str]:
    from streetcross_ref.config import ARCPConfig, AtteNetConfig

    if isinstance(config, AtteNetConfig):
        return ["image"]
    if isinstance(config, ARCPConfig):
        return (["window", "mask"] if config.uses_motion else []) + (["image"] if config.uses_image else [])
    return ["window", "mask"]


def output_names(config) -> list[str]:
    """The main outputs (SPEC section 4 names) the wrapper returns, in order."""
    from streetcross_ref.config import ARCPConfig, AtteNetConfig

    if isinstance(config, AtteNetConfig):
        return ["logits", "probs", "features"]
    if isinstance(config, ARCPConfig):
        return ["p_cross", "logits", "probs"]
    return ["mean", "sigma", "rho", "p_valid"] + (["quat"] if config.profile == "pose" else [])


def make_wrapper(model, config):
    """A module taking the reference forward's inputs positionally and returning the main outputs as a tuple."""
    import torch

    class Wrapper(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.model = model
            self.inputs = input_names(config)
            self.outputs = output_names(config)

        def forward(self, *args):
            out = self.model(**dict(zip(self.inputs, args)))
            return tuple(out[name] for name in self.outputs)

    return Wrapper().eval()


def random_inputs(config, batch: int, seed: int) -> dict:
    """Numpy f32 inputs: the exporter's random scene / image generators."""
    import numpy as np

    from export_weights import arcp_inputs, random_image
    from streetcross_ref.config import ARCPConfig, AtteNetConfig
    from streetcross_ref.scenes import random_scene

    rng = np.random.default_rng(seed)
    if isinstance(config, AtteNetConfig):
        return {"image": random_image(rng, batch, config)}
    if isinstance(config, ARCPConfig):
        return {k: v.numpy() for k, v in arcp_inputs(rng, batch, config).items()}
    window, mask = random_scene(rng, batch, config.n_max, config.t_obs, config.profile)
    return {"window": window.astype(np.float32), "mask": mask.astype(np.float32)}


def _last_valid_onehot(values, valid):
    """``ia_tcnn.last_valid`` as a one-hot select instead of ``gather``: the same values, exactly.

    The exporter turns the reference's ``values.gather(2, index)`` (index
    narrower than values in the last dim, which torch allows) into a
    GatherElements that ONNX Runtime accepts and OpenVINO rejects ("data and
    indices must have equal or intersecting dimensions"). x*1 + 0*others is x
    for finite inputs, so the exported graph computes the same numbers.
    """
    import torch

    steps = torch.arange(values.shape[2], device=values.device)
    last = torch.where(valid, steps, -1).amax(dim=-1)
    onehot = (steps == last[..., None]).to(values.dtype)  # [B, N, T]; all zero for a never-valid slot
    return (values * onehot[..., None]).sum(dim=2)


def _traced_batch(self, window, mask, image) -> int:
    """``ARCP.check_inputs`` for the tracer: the batch size as a plain int.

    Under tracing shapes are tensors, so the reference's check (a set of batch
    sizes) fails; the same inputs have just passed it in eager mode (``prepare``
    runs the wrapper before exporting), and the export is for fixed shapes.
    """
    first = next(t for t in (window, mask, image) if t is not None)
    return int(first.shape[0])


def _value_at_onehot(values, step):
    """``ia_tcnn.value_at`` as a one-hot select, for the reason of ``_last_valid_onehot``."""
    import torch

    steps = torch.arange(values.shape[2], device=values.device)
    onehot = (steps == step.clamp_min(0)[..., None]).to(values.dtype)  # [B, N, T]
    return (values * onehot[..., None]).sum(dim=2)


def _nearest_slots_topk(dist, k: int):
    """``ia_tcnn.nearest_slots`` as a TopK: the exporter has no stable Sort.

    The same indices wherever the k nearest distances are distinct (random
    scenes: always); equal distances are the unusable slots' inf, whose
    order ``ego_views`` discards (they become -1).
    """
    import torch

    return torch.topk(dist, min(k, dist.shape[-1]), dim=-1, largest=False, sorted=True).indices


@contextlib.contextmanager
def onnx_friendly():
    """While exporting: one-hot selects for ``last_valid`` and ``value_at``, a TopK for
    ``nearest_slots``, ``_traced_batch`` for ``ARCP.check_inputs``."""
    from streetcross_ref import arcp, ia_tcnn

    saved = ia_tcnn.last_valid, ia_tcnn.value_at, ia_tcnn.nearest_slots, arcp.ARCP.check_inputs
    ia_tcnn.last_valid = _last_valid_onehot  # residual_base (used by ARCP too) looks it up here
    ia_tcnn.value_at = _value_at_onehot
    ia_tcnn.nearest_slots = _nearest_slots_topk
    arcp.ARCP.check_inputs = _traced_batch
    try:
        yield
    finally:
        ia_tcnn.last_valid, ia_tcnn.value_at, ia_tcnn.nearest_slots, arcp.ARCP.check_inputs = saved


def export_onnx(wrapper, inputs: dict, names_in: list[str], names_out: list[str], path: Path) -> None:
    import torch

    args = tuple(torch.from_numpy(inputs[n]) for n in names_in)
    with warnings.catch_warnings(), onnx_friendly():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            wrapper, args, str(path), opset_version=17, dynamo=False,
            input_names=names_in, output_names=names_out, do_constant_folding=True,
        )


def prepare(net: Network, workdir: Path) -> Path:
    """Weight file, ONNX file, input file and PyTorch reference outputs of one network, in workdir/net.name."""
    import numpy as np
    import torch

    from export_weights import random_model
    from streetcross_ref.files import stored_weights, write_safetensors, write_weights

    out = workdir / net.name
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    if net.weights is not None:  # the shipped values, stored as f32 for every runtime alike
        model = net.shipped_model()
        config = model.config
    else:
        config = net.config()
        model = random_model(config, net.seed).eval()
    weights = stored_weights(model, "f32")
    write_weights(out / "weights.safetensors", config, weights)
    model.load_state_dict(weights, strict=False)  # exactly the stored values (already f32)
    inputs = random_inputs(config, net.batch, net.input_seed)
    if net.valid is not None:  # the robot's case: the other slots are empty
        for key in ("window", "mask"):
            if key in inputs:
                inputs[key][:, net.valid:] = 0.0
    write_safetensors(out / "input.safetensors", {k: torch.from_numpy(v) for k, v in inputs.items()}, {})
    wrapper = make_wrapper(model, config)
    names_in, names_out = input_names(config), output_names(config)
    with torch.inference_mode():
        ref = wrapper(*(torch.from_numpy(inputs[n]) for n in names_in))
    np.savez(out / "reference.npz", **{n: t.numpy() for n, t in zip(names_out, ref)})
    np.savez(out / "inputs.npz", **inputs)
    export_onnx(wrapper, inputs, names_in, names_out, out / "model.onnx")
    meta = {"network": net.name, "kind": net.kind, "batch": net.batch, "inputs": names_in, "outputs": names_out,
            "valid": net.valid}
    (out / "meta.json").write_text(json.dumps(meta))
    return out


# --------------------------------------------------------------------------
# Statistics and checks (pure; tested)


def summarise(times_ms: list[float]) -> dict:
    """Median and p90 (linear interpolation) of per-call times."""
    ordered = sorted(times_ms)
    return {"median_ms": statistics.median(ordered), "p90_ms": percentile(ordered, 90.0), "iters": len(ordered)}


def percentile(ordered: list[float], q: float) -> float:
    if not ordered:
        raise ValueError("no samples")
    pos = (len(ordered) - 1) * q / 100.0
    lo, hi = math.floor(pos), math.ceil(pos)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


def combine_rounds(rounds: list[dict]) -> dict:
    """One figure from several fresh-process rounds: the median of the rounds' medians and of their p90s."""
    return {
        "median_ms": statistics.median(r["median_ms"] for r in rounds),
        "p90_ms": statistics.median(r["p90_ms"] for r in rounds),
        "rounds": len(rounds),
        "round_medians_ms": [r["median_ms"] for r in rounds],
    }


def check_outputs(got: dict, want: dict, tol: float = TOLERANCE) -> dict:
    """Per output: max abs error and whether every element is within tol*max(1,|want|)."""
    import numpy as np

    report, ok = {}, True
    for name, w in want.items():
        if name not in got:
            report[name] = {"max_abs": None, "ok": False, "problem": "missing"}
            ok = False
            continue
        g = np.asarray(got[name], dtype=np.float64)
        w = np.asarray(w, dtype=np.float64)
        if g.shape != w.shape:
            report[name] = {"max_abs": None, "ok": False, "problem": f"shape {list(g.shape)} != {list(w.shape)}"}
            ok = False
            continue
        err = np.abs(g - w)
        within = bool(np.all(err <= tol * np.maximum(1.0, np.abs(w))))
        report[name] = {"max_abs": float(err.max()) if err.size else 0.0, "ok": within}
        ok &= within
    return {"ok": ok, "outputs": report}


def best_peer(timings: dict, peers=FP32_PEERS) -> tuple[str | None, float | None]:
    """The fastest peer by median (fp32 peers only by default)."""
    candidates = [(t["median_ms"], p) for p, t in timings.items() if p in peers and t and t.get("median_ms")]
    if not candidates:
        return None, None
    ms, name = min(candidates)
    return name, ms


def speedup(engine_ms: float | None, peer_ms: float | None) -> float | None:
    """How many times faster the engine is than the peer (peer time / engine time)."""
    if not engine_ms or not peer_ms:
        return None
    return peer_ms / engine_ms


def build_row(network: str, batch: int, threads: int, timings: dict, checks: dict, load: dict) -> dict:
    """One table row: each runtime's timing (None when it did not run), the best fp32 peer and the speed-up."""
    peer, peer_ms = best_peer(timings)
    engine = timings.get("engine")
    engine_ms = engine["median_ms"] if engine else None
    row = {
        "network": network,
        "batch": batch,
        "threads": threads,
        "load": load,
        "timings": {rt: timings.get(rt) for rt in RUNTIMES},
        "checks": {rt: checks.get(rt) for rt in RUNTIMES},
        "best_fp32_peer": peer,
        "best_fp32_peer_median_ms": peer_ms,
        "engine_speedup": speedup(engine_ms, peer_ms),
    }
    if batch > 1:
        row["windows_per_s"] = {
            rt: (batch * 1000.0 / t["median_ms"]) if t else None for rt, t in row["timings"].items()
        }
    return row


def _cell(timing: dict | None, check: dict | None) -> str:
    if not timing:
        return "-"
    flag = "" if check is None or check.get("ok") else "!"
    return f"{timing['median_ms']:.3f}/{timing['p90_ms']:.3f}{flag}"


def format_table(rows: list[dict]) -> str:
    """The plain-text table: median/p90 ms per runtime ("!" marks outputs outside the tolerance)."""
    header = ["network", "B", "T", "load"] + [f"{rt} med/p90" for rt in RUNTIMES] + ["best fp32 peer", "speed-up"]
    lines = [header]
    for r in rows:
        load = r.get("load") or {}
        load_text = f"{load.get('start', float('nan')):.2f}-{load.get('end', float('nan')):.2f}"
        peer = f"{r['best_fp32_peer']} {r['best_fp32_peer_median_ms']:.3f}" if r["best_fp32_peer"] else "-"
        up = f"{r['engine_speedup']:.2f}x" if r["engine_speedup"] is not None else "n/a"
        lines.append(
            [r["network"], str(r["batch"]), str(r["threads"]), load_text]
            + [_cell(r["timings"].get(rt), r["checks"].get(rt)) for rt in RUNTIMES]
            + [peer, up]
        )
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    text = ["  ".join(c.ljust(w) for c, w in zip(line, widths)).rstrip() for line in lines]
    text.insert(1, "  ".join("-" * w for w in widths))
    for r in rows:
        if r.get("windows_per_s"):
            per_s = ", ".join(f"{rt} {v:,.0f}" for rt, v in r["windows_per_s"].items() if v)
            text.append(f"{r['network']} T={r['threads']}: windows/s: {per_s}")
    return "\n".join(text)


# --------------------------------------------------------------------------
# Workers (each in a fresh process)


def _load_case(case: Path):
    import numpy as np

    meta = json.loads((case / "meta.json").read_text())
    inputs = dict(np.load(case / "inputs.npz"))
    ref = dict(np.load(case / "reference.npz"))
    return meta, inputs, ref


def _time_calls(call, iters: int, warmup: int) -> list[float]:
    for _ in range(warmup):
        call()
    times = []
    for _ in range(iters):
        t0 = time.perf_counter_ns()
        call()
        times.append((time.perf_counter_ns() - t0) / 1e6)
    return times


def worker(runtime: str, case: Path, threads: int, iters: int, warmup: int) -> dict:
    import numpy as np

    meta, inputs, ref = _load_case(case)
    feeds = {n: np.ascontiguousarray(inputs[n]) for n in meta["inputs"]}
    names_out = meta["outputs"]
    if runtime == "pytorch":
        import torch

        torch.set_num_interop_threads(1)
        torch.set_num_threads(threads)
        from streetcross_ref.files import load_weights

        model = load_weights(case / "weights.safetensors").eval()
        wrapper = make_wrapper(model, model.config)
        args = tuple(torch.from_numpy(feeds[n]) for n in meta["inputs"])

        def call():
            with torch.inference_mode():
                return wrapper(*args)

        outputs = [t.numpy() for t in call()]
        version = torch.__version__
    elif runtime == "onnxruntime":
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        session = ort.InferenceSession(str(case / "model.onnx"), options, providers=["CPUExecutionProvider"])

        def call():
            return session.run(names_out, feeds)

        outputs = call()
        version = ort.__version__
    elif runtime in ("openvino", "openvino-default"):
        import openvino as ov

        core = ov.Core()
        properties = {"INFERENCE_NUM_THREADS": threads, "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": 1}
        if runtime == "openvino":
            properties["INFERENCE_PRECISION_HINT"] = "f32"
        compiled = core.compile_model(core.read_model(str(case / "model.onnx")), "CPU", properties)
        request = compiled.create_infer_request()

        def call():
            return request.infer(feeds, share_inputs=True)

        result = call()
        outputs = [np.array(result[port]) for port in compiled.outputs]  # the ONNX outputs' order
        precision = compiled.get_property("INFERENCE_PRECISION_HINT")
        precision = precision.get_type_name() if hasattr(precision, "get_type_name") else str(precision)
        version = f"{ov.__version__.split('-')[0]} (inference precision {precision})"
    else:
        raise ValueError(f"unknown runtime {runtime}")
    check = check_outputs(dict(zip(names_out, outputs)), ref)
    stats = summarise(_time_calls(call, iters, warmup))
    return {"runtime": runtime, "version": version, "threads": threads, **stats, "check": check}


# What `--isa avx2` sets for each runtime's process. oneDNN (under OpenVINO's
# CPU plugin and PyTorch's convolutions) reads ONEDNN_MAX_CPU_ISA, PyTorch's
# own kernels ATEN_CPU_CAPABILITY, the engine STREETCROSS_ISA. ONNX Runtime's
# MLAS picks its kernels from cpuid and has no such switch: on an AVX-512
# machine its row stays AVX-512 (the report says so).
ISA_ENV = {
    "native": {},
    "avx2": {"STREETCROSS_ISA": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2"},
    "avx512": {"STREETCROSS_ISA": "avx512", "ONEDNN_MAX_CPU_ISA": "AVX512_CORE", "ATEN_CPU_CAPABILITY": "avx512"},
}
ISA_UNRESTRICTED = {"avx2": ["onnxruntime"], "avx512": ["onnxruntime"], "native": []}
_ISA = ["native"]  # set by main from --isa
_ENGINE_CALIBRATE = [False]  # set by main from --engine-calibrate


def isa_env() -> dict:
    return ISA_ENV[_ISA[0]]


def run_worker(runtime: str, case: Path, threads: int, iters: int, warmup: int) -> dict:
    """One fresh process for one runtime; its result, or {"error": ...}."""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads), **isa_env()}
    cmd = [
        sys.executable, str(Path(__file__).resolve()), "--worker", runtime, "--case", str(case),
        "--threads", str(threads), "--iters", str(iters), "--warmup", str(warmup),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=3600)
    for line in proc.stdout.splitlines():
        if line.startswith(RESULT_MARK):
            return json.loads(line[len(RESULT_MARK):])
    tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
    return {"error": f"{runtime} worker exited {proc.returncode}: {tail}"}


def run_engine_bench(engine: Path, case: Path, meta: dict, threads: int, iters: int) -> dict:
    """`streetcross bench ... --json`; {"error": ...} when the binary or its bench command is missing."""
    if not engine.exists():
        return {"error": f"engine binary {engine} not found (build it: cargo build --release)"}
    cmd = [
        str(engine), "bench", "--network", meta["kind"], "--weights", str(case / "weights.safetensors"),
        "--batch", str(meta["batch"]), "--threads", str(threads), "--iters", str(iters), "--json",
    ]
    if meta.get("valid") is not None:
        cmd += ["--valid", str(meta["valid"])]
    if _ENGINE_CALIBRATE[0]:
        cmd += ["--calibrate"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600, env={**os.environ, **isa_env()})
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or proc.stdout.strip().splitlines() or ["(no output)"])[0]
        return {"error": f"engine bench unavailable or failed (exit {proc.returncode}): {tail}"}
    for line in reversed(proc.stdout.strip().splitlines()):
        if line.startswith("{"):
            out = json.loads(line)
            got = {"median_ms": out["median_ms"], "p90_ms": out["p90_ms"], "iters": out.get("iters"), "isa": out.get("isa")}
            if out.get("conv_algorithms") is not None:
                got["conv_algorithms"] = out["conv_algorithms"]
            return got
    return {"error": f"engine bench exited 0 but printed no JSON object (stdout {proc.stdout.strip()[:200]!r}); "
                     "does this binary have the bench command yet?"}


def run_engine_check(engine: Path, case: Path, threads: int) -> dict | None:
    """`streetcross run` on the input file, compared with the PyTorch reference; None without a binary."""
    from streetcross_ref.files import read_safetensors

    if not engine.exists():
        return None
    out = case / f"engine_out_t{threads}.safetensors"
    out.unlink(missing_ok=True)
    cmd = [
        str(engine), "run", "--weights", str(case / "weights.safetensors"), "--input", str(case / "input.safetensors"),
        "--output", str(out), "--threads", str(threads),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=3600, env={**os.environ, **isa_env()})
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[0]
        return {"ok": False, "outputs": {}, "problem": f"streetcross run failed (exit {proc.returncode}): {tail}"}
    if not out.exists():
        return {"ok": False, "outputs": {}, "problem": f"streetcross run exited 0 but wrote no {out.name}"}
    _, _, ref = _load_case(case)
    tensors, _ = read_safetensors(out)
    return check_outputs({k: v.float().numpy() for k, v in tensors.items()}, ref)


# --------------------------------------------------------------------------
# Driver


def loadavg() -> float:
    return os.getloadavg()[0]


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def cpu_flags() -> list[str]:
    """The SIMD flags that matter here (avx2, fma, avx512*, amx*), from /proc/cpuinfo."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = line.split(":", 1)[1].split()
                return sorted(f for f in flags if f in ("avx2", "fma") or f.startswith(("avx512", "amx")))
    except OSError:
        pass
    return []


def measure(net: Network, case: Path, threads: int, args, log) -> dict:
    meta = json.loads((case / "meta.json").read_text())
    rounds: dict[str, list[dict]] = {rt: [] for rt in RUNTIMES}
    errors: dict[str, str] = {}
    checks: dict[str, dict] = {}
    versions: dict[str, str] = {}
    load_start = loadavg()
    # A CNN call takes ~100x an IA-TCNN call: fewer calls give the same
    # stable median in a run that still ends in reasonable time.
    iters = args.iters if net.kind == "ia_tcnn" or net.weights is not None else args.cnn_iters
    warmup = args.warmup if args.warmup is not None else max(2, iters // 10)
    for r in range(args.rounds):
        order = RUNTIMES[r % len(RUNTIMES):] + RUNTIMES[: r % len(RUNTIMES)]  # rotate who goes first
        for rt in order:
            if rt in errors:
                continue
            if rt == "engine":
                res = run_engine_bench(args.engine, case, meta, threads, iters)
            else:
                res = run_worker(rt, case, threads, iters, warmup)
            if "error" in res:
                errors[rt] = res["error"]
                log(f"  {net.name} T={threads} {rt}: {res['error']}")
                continue
            if "check" in res:
                checks[rt] = res["check"]
                versions[rt] = res["version"]
            rounds[rt].append(res)
            log(f"  {net.name} T={threads} round {r + 1} {rt}: median {res['median_ms']:.3f} ms, "
                f"p90 {res['p90_ms']:.3f} ms (load {loadavg():.2f})")
    engine_check = run_engine_check(args.engine, case, threads)
    if engine_check is not None:
        checks["engine"] = engine_check
    timings = {rt: combine_rounds(rs) if rs else None for rt, rs in rounds.items()}
    row = build_row(net.name, net.batch, threads, timings, checks, {"start": load_start, "end": loadavg()})
    row["errors"] = errors
    row["versions"] = versions
    row["description"] = net.description
    return row


def format_checks(rows: list[dict]) -> str:
    lines = ["output checks against PyTorch (max abs error; tolerance 1e-4*max(1,|want|)):"]
    for r in rows:
        for rt, check in r["checks"].items():
            if check is None:
                continue
            parts = []
            for name, o in check["outputs"].items():
                value = "missing" if o.get("max_abs") is None else f"{o['max_abs']:.2e}"
                parts.append(f"{name} {value}{'' if o['ok'] else ' FAIL'}")
            extra = f" ({check['problem']})" if check.get("problem") else ""
            lines.append(f"  {r['network']} T={r['threads']} {rt}: {'ok' if check['ok'] else 'OUTSIDE'}{extra}: "
                         + ", ".join(parts))
    return "\n".join(lines)


def parse_list(text: str, kind=str) -> list:
    return [kind(x) for x in text.split(",") if x.strip()]


def parse_args(argv):
    parser = argparse.ArgumentParser(
        description="Time the engine against PyTorch, ONNX Runtime and OpenVINO (issue 6).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("Usage:")[1] if "Usage:" in __doc__ else None,
    )
    parser.add_argument("--networks", default=",".join(NETWORKS), help="comma list of %(default)s")
    parser.add_argument("--threads", default="1,2", help="comma list of thread counts (default: %(default)s)")
    parser.add_argument("--iters", type=int, default=200, help="timed calls per round (default: %(default)s)")
    parser.add_argument("--cnn-iters", type=int, default=60,
                        help="timed calls per round for attenet50 and arcp (default: %(default)s)")
    parser.add_argument("--warmup", type=int, default=None, help="untimed calls first (default: max(2, iters/10))")
    parser.add_argument("--rounds", type=int, default=3, help="fresh processes per runtime (default: %(default)s)")
    parser.add_argument("--json", type=Path, help="write the table as JSON here")
    parser.add_argument("--engine", type=Path, default=REPO / "target" / "release" / "streetcross",
                        help="engine binary (default: %(default)s)")
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/compare_runtimes"),
                        help="weights, ONNX and IO files go here (default: %(default)s)")
    parser.add_argument("--isa", choices=tuple(ISA_ENV), default="native",
                        help="restrict every runtime to this instruction set where it allows it "
                             "(see ISA_ENV; default: %(default)s)")
    parser.add_argument("--engine-calibrate", action="store_true",
                        help="time the engine with `bench --calibrate`: each conv layer's algorithm measured on "
                             "this CPU at load instead of chosen by the cost rule")
    parser.add_argument("--worker", choices=PEERS, help=argparse.SUPPRESS)
    parser.add_argument("--case", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.iters < 1 or args.cnn_iters < 1 or args.rounds < 1:
        parser.error("--iters, --cnn-iters and --rounds must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker:
        threads = int(args.threads)
        warmup = args.warmup if args.warmup is not None else max(2, args.iters // 10)
        result = worker(args.worker, args.case, threads, args.iters, warmup)
        print(RESULT_MARK + json.dumps(result), flush=True)
        return 0
    _ISA[0] = args.isa
    _ENGINE_CALIBRATE[0] = args.engine_calibrate
    needs = {"avx2": "avx2", "avx512": "avx512f"}.get(args.isa)
    if needs is not None and needs not in cpu_flags():
        print(f"compare_runtimes.py: --isa {args.isa}: this CPU lacks it (flags {cpu_flags()})", file=sys.stderr)
        return 2
    names = parse_list(args.networks)
    unknown = [n for n in names if n not in NETWORKS]
    if unknown:
        print(f"compare_runtimes.py: unknown networks {unknown}; known: {list(NETWORKS)}", file=sys.stderr)
        return 2
    threads_list = parse_list(args.threads, int)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    if not args.engine.exists():
        log(f"note: engine binary {args.engine} not found; the engine column stays empty "
            "(build it: cargo build --release)")
    rows = []
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    for name in names:
        net = NETWORKS[name]
        log(f"{name}: building, exporting (load {loadavg():.2f})")
        case = prepare(net, args.workdir)
        for threads in threads_list:
            rows.append(measure(net, case, threads, args, log))
    table = format_table(rows)
    print(table)
    print()
    print(format_checks(rows))
    errors = {f"{r['network']} T={r['threads']} {rt}": e for r in rows for rt, e in r["errors"].items()}
    if errors:
        print()
        print("did not run:")
        for key, e in errors.items():
            print(f"  {key}: {e}")
    if args.json:
        report = {
            "started": started,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "isa_flags": cpu_flags(),
                        "python": platform.python_version()},
            "engine_calibrate": args.engine_calibrate,
            "isa": {"requested": args.isa, "environment": isa_env(), "not_restricted": ISA_UNRESTRICTED[args.isa]},
            "iters": args.iters,
            "cnn_iters": args.cnn_iters,
            "rounds": args.rounds,
            "tolerance": TOLERANCE,
            "rows": rows,
        }
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
