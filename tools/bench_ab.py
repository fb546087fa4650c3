#!/usr/bin/env python3
"""Two or more engine binaries, or one with different flags, timed back to back.

    tools/bench_ab.py LABEL=BINARY[:FLAG...] LABEL=BINARY[:FLAG...] ... [--cases DIR] [--rounds 3]

Runs `streetcross bench --json` on every case `tools/compare_runtimes.py` left
in DIR (default /tmp/compare_runtimes: each case folder's weights.safetensors
and meta.json) and on a seeded AtteNet-50, at 1 and 2 threads, with the
binaries interleaved call by call and round by round, so a phase of a noisy
machine hits them alike. Prints a Markdown table of the medians of the
rounds' medians and each binary's ratio to the first. Used for a change that
must not cost speed: build the old commit's binary, then

    tools/bench_ab.py before=old/streetcross after=target/release/streetcross \\
        "calibrated=target/release/streetcross:--calibrate"
"""
import argparse
import json
import statistics
import subprocess
import tempfile
from pathlib import Path

# AtteNet-50 at 224 x 224 (seeded weights: time does not depend on values).
ATTENET50 = {"network": "attenet", "format_version": 1, "bn_eps": 1e-05,
             "classes": ["red", "green", "yellow", "off"], "fit": "crop",
             "mean": [0.485, 0.456, 0.406], "std": [0.229, 0.224, 0.225],
             "resize": 224, "size": 224, "se_reduction": 16, "units": [3, 4, 6, 3], "width": 1.0}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("binaries", nargs="+", help="LABEL=BINARY[:FLAG...]")
    parser.add_argument("--cases", type=Path, default=Path("/tmp/compare_runtimes"))
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--threads", default="1,2")
    args = parser.parse_args()
    bins = {}
    for spec in args.binaries:
        label, _, rest = spec.partition("=")
        path, *flags = rest.split(":")
        if not label or not Path(path).exists():
            parser.error(f"{spec!r}: want LABEL=BINARY[:FLAG...] with an existing binary")
        bins[label] = (path, flags)
    config = Path(tempfile.mkdtemp()) / "attenet50.json"
    config.write_text(json.dumps(ATTENET50))
    cases = [(c.name, json.loads((c / "meta.json").read_text()), ["--weights", str(c / "weights.safetensors")])
             for c in sorted(args.cases.iterdir()) if (c / "meta.json").exists()] if args.cases.is_dir() else []
    cases.append(("attenet50 (seeded)", {"kind": "attenet", "batch": 1}, ["--config", str(config)]))
    rows: dict = {}
    for _ in range(args.rounds):
        for name, meta, source in cases:
            for threads in (int(t) for t in args.threads.split(",")):
                for label, (path, flags) in bins.items():
                    iters = 20 if "attenet50" in name else 200
                    cmd = [path, "bench", "--network", meta["kind"], *source, "--batch", str(meta["batch"]),
                           "--threads", str(threads), "--iters", str(iters), "--json", *flags]
                    if meta.get("valid") is not None:
                        cmd += ["--valid", str(meta["valid"])]
                    out = subprocess.run(cmd, capture_output=True, text=True)
                    lines = [line for line in out.stdout.splitlines() if line.startswith("{")]
                    ms = json.loads(lines[-1])["median_ms"] if lines else float("nan")
                    rows.setdefault((name, threads), {}).setdefault(label, []).append(ms)
    labels = list(bins)
    print("| case | threads | " + " | ".join(f"{l} ms" for l in labels) + " | "
          + " | ".join(f"{l} / {labels[0]}" for l in labels[1:]) + " |")
    print("|---|---:|" + "---:|" * (2 * len(labels) - 1))
    for (name, threads), by_label in rows.items():
        medians = [statistics.median(by_label[l]) for l in labels]
        ratios = [f"{m / medians[0]:.3f}" for m in medians[1:]]
        print(f"| {name} | {threads} | " + " | ".join(f"{m:.3f}" for m in medians) + " | " + " | ".join(ratios) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
