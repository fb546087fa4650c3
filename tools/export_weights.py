#!/usr/bin/env python3
"""Write IA-TCNN weight files and reference IO files for the Rust engine.

Modes:
  --golden                 the committed golden cases (tests/golden), same bytes every run
  --config C.json --seed S seeded random-init weights for a config
  --checkpoint CKPT.pt     weights of a trained checkpoint ({"config", "state_dict"})

A weight file holds the state_dict (optionally rounded to f16/bf16) and the
full config in __metadata__["config"]. An IO file holds inputs, outputs and
the per-block trace, computed in float64 from the weights exactly as stored
and saved as float32.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from streetcross_ref import (
    IATCNN,
    ConfigError,
    IATCNNConfig,
    load_checkpoint,
    reference_outputs,
    stored_weights,
    write_io,
    write_weights,
)
from streetcross_ref.scenes import random_scene

GOLDEN_BATCH = 3
GOLDEN_DIR = Path(__file__).resolve().parent.parent / "tests" / "golden"
FULL_SIZE_LIMIT = 4 * 1024 * 1024  # the real-size golden must stay small enough to commit


@dataclass(frozen=True)
class GoldenCase:
    """One committed case; its seed draws both the weights and the scene."""

    name: str
    seed: int
    config: dict = field(default_factory=dict)
    dtype: str = "f32"

    def build_config(self) -> IATCNNConfig:
        small = {"filters": 32, "kernel": 30, "t_obs": 8, "t_pred": 12}
        return IATCNNConfig(**{**small, **self.config, "trained_on": f"random init, seed {self.seed}"})


GOLDEN_CASES = (
    GoldenCase("ia_tcnn_xy", 101, {"profile": "xy", "n_max": 5}),
    GoldenCase(
        "ia_tcnn_pose", 102,
        {"profile": "pose", "n_max": 4, "t_obs": 10, "t_pred": 8, "origin": "centroid", "input_scale": 0.5},
    ),
    GoldenCase("ia_tcnn_xy_deep", 103, {"profile": "xy", "n_max": 3, "convs_per_block": 2, "kernel": 7}),
    GoldenCase(
        "ia_linconv_xy", 104,
        {"variant": "ia_linconv", "profile": "xy", "n_max": 3, "residual": False, "mask_channel": False},
    ),
    GoldenCase(
        "ia_linconv_pose", 105,
        {"variant": "ia_linconv", "profile": "pose", "n_max": 4, "origin": "centroid"},
        dtype="bf16",
    ),
    GoldenCase(
        "ia_drestcnn_xy", 106,
        {"variant": "ia_drestcnn", "profile": "xy", "n_max": 5, "origin": "centroid", "input_scale": 0.25},
    ),
    GoldenCase("ia_drestcnn_pose", 107, {"variant": "ia_drestcnn", "profile": "pose", "n_max": 3, "convs_per_block": 2}),
    GoldenCase("ia_tcnn_xy_full", 108, {"profile": "xy", "n_max": 16, "filters": 128}, dtype="f16"),
)


def random_model(config: IATCNNConfig, seed: int) -> IATCNN:
    """torch's default initialisation, seeded."""
    torch.manual_seed(seed)
    return IATCNN(config)


def write_example(
    path: Path, case: str, config: IATCNNConfig, weights: dict, weights_name: str, batch: int, seed: int
) -> None:
    """An IO file for a random scene (inputs from a numpy generator seeded with ``seed``)."""
    rng = np.random.default_rng(seed)
    window, mask = random_scene(rng, batch, config.n_max, config.t_obs, config.profile)
    window, mask = torch.from_numpy(window), torch.from_numpy(mask)
    outputs = reference_outputs(config, weights, window, mask)
    write_io(path, case, seed, weights_name, window, mask, outputs)


def write_golden(out_dir: Path) -> list[Path]:
    """Every golden case's weight and IO file, in case order."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for case in GOLDEN_CASES:
        config = case.build_config()
        weights = stored_weights(random_model(config, case.seed), case.dtype)
        weights_path = out_dir / f"{case.name}.safetensors"
        io_path = out_dir / f"{case.name}.io.safetensors"
        write_weights(weights_path, config, weights)
        write_example(io_path, case.name, config, weights, weights_path.name, GOLDEN_BATCH, case.seed)
        written += [weights_path, io_path]
    full = out_dir / "ia_tcnn_xy_full.safetensors"
    if full.stat().st_size >= FULL_SIZE_LIMIT:
        raise SystemExit(f"{full} is {full.stat().st_size} bytes, over the {FULL_SIZE_LIMIT} byte limit")
    return written


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Export IA-TCNN weights (safetensors) and reference IO files for the Rust engine.",
        epilog=(
            "examples:\n"
            "  export_weights.py --golden [--out-dir tests/golden]\n"
            "  export_weights.py --config C.json --seed S --out W.safetensors [--dtype f32|f16|bf16]\n"
            "                    [--example-out IO.safetensors --batch B --example-seed S2]\n"
            "  export_weights.py --checkpoint CKPT.pt --out W.safetensors [--dtype f32|f16|bf16]\n"
            "                    [--example-out IO.safetensors --batch B --example-seed S2]"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--golden", action="store_true", help="write every golden case (weights + IO)")
    mode.add_argument("--config", type=Path, help="JSON config of a random-init model (needs --seed)")
    mode.add_argument("--checkpoint", type=Path, help='torch checkpoint {"config": ..., "state_dict": ...}')
    parser.add_argument("--out-dir", type=Path, default=GOLDEN_DIR, help="golden output folder (default: %(default)s)")
    parser.add_argument("--seed", type=int, help="torch seed of the random initialisation (with --config)")
    parser.add_argument("--out", type=Path, help="weight file to write")
    parser.add_argument("--dtype", choices=("f32", "f16", "bf16"), default="f32", help="stored weight dtype (default: f32)")
    parser.add_argument("--example-out", type=Path, help="also write an IO file for a random scene")
    parser.add_argument("--batch", type=int, default=GOLDEN_BATCH, help="batch size of the example (default: %(default)s)")
    parser.add_argument("--example-seed", type=int, default=0, help="seed of the example's scene (default: %(default)s)")
    args = parser.parse_args(argv)
    if not args.golden and args.out is None:
        parser.error("--out is required with --config or --checkpoint")
    if (args.config is None) != (args.seed is None):
        parser.error("--seed goes with --config, and --config needs it")
    if args.batch < 1:
        parser.error("--batch must be >= 1")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)  # one fixed reduction order, and these models are too small to gain
    if args.golden:
        for path in write_golden(args.out_dir):
            print(f"{path}  {path.stat().st_size} bytes")
        return 0
    try:
        if args.config is not None:
            config = IATCNNConfig.from_dict(json.loads(args.config.read_text()))
            model = random_model(config, args.seed)
        else:
            model = load_checkpoint(args.checkpoint)
            config = model.config
    except ConfigError as error:
        print(f"export_weights.py: {error}", file=sys.stderr)
        return 2
    weights = stored_weights(model, args.dtype)
    write_weights(args.out, config, weights)
    print(f"{args.out}  {args.out.stat().st_size} bytes")
    if args.example_out is not None:
        write_example(
            args.example_out, args.out.stem, config, weights, args.out.name, args.batch, args.example_seed
        )
        print(f"{args.example_out}  {args.example_out.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
