"""The trainer: its windows from the engine's export, target alignment, a training step, export.

The windowing itself (slot order, masks, which windows are kept) is the engine's and is tested
in Rust (tests/cli.rs, export-windows --dataset eth_ucy); here windows are built directly.
"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import train_ia_tcnn as T  # noqa: E402
from streetcross_ref import IATCNN, IATCNNConfig, MotionLoss  # noqa: E402
from streetcross_ref.config import config_from_json  # noqa: E402
from streetcross_ref.files import load_weights, read_safetensors, write_safetensors  # noqa: E402


def xy_of(frame: float, ped: float) -> tuple[float, float]:
    """A position that encodes (frame, ped), so any misalignment shows."""
    return ped * 100.0 + frame / 10.0, -ped


# 21 distinct frames (0, 10, ..., 190, then 500: a gap is not a break) and the frame indices
# at which each of 4 pedestrians has a row. ped 7: every frame. ped 3: from index 2. ped 5:
# indices 2..10. ped 9: from index 12, so only ever in a window's future (never a slot).
TINY_FRAMES = [10.0 * i for i in range(20)] + [500.0]
TINY_ROWS = {7.0: range(21), 3.0: range(2, 21), 5.0: range(2, 11), 9.0: range(12, 21)}
# Its two Social-GAN windows (first frame index, slots): by first detection, ties by the
# smaller id (7 at index 0 or 1, then 3 and 5 at index 2).
TINY_WINDOWS = [(0, (7.0, 3.0, 5.0)), (1, (7.0, 3.0, 5.0))]


def tiny_windows(n_max: int = 4) -> T.Windows:
    """The windows of the tiny table, built directly (20 frames each: 8 observed, 12 future)."""
    seq = np.zeros((len(TINY_WINDOWS), n_max, 20, 2), np.float32)
    present = np.zeros((len(TINY_WINDOWS), n_max, 20), np.float32)
    for w, (start, peds) in enumerate(TINY_WINDOWS):
        for n, ped in enumerate(peds[:n_max]):
            for t in range(20):
                if start + t in TINY_ROWS[ped]:
                    present[w, n, t] = 1.0
                    seq[w, n, t] = xy_of(TINY_FRAMES[start + t], ped)
    seen = np.array([len(peds) for _, peds in TINY_WINDOWS], np.int64)
    return T.Windows(seq[:, :, :8], present[:, :, :8], seq[:, :, 8:], present[:, :, 8:], seen)


def write_tiny_table(path: Path) -> None:
    """The tiny table as a Social-GAN file (ids written as floats, rows not sorted by id)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f"{f:.1f}\t{ped:.1f}\t{xy_of(f, ped)[0]!r}\t{xy_of(f, ped)[1]!r}"
             for i, f in enumerate(TINY_FRAMES) for ped, rows in TINY_ROWS.items() if i in rows]
    path.write_text("\n".join(lines) + "\n")


def test_tiny_windows_are_what_the_tests_say():
    w = tiny_windows()
    assert len(w) == 2 and w.window.shape == (2, 4, 8, 2) and w.future.shape == (2, 4, 12, 2)
    np.testing.assert_array_equal(w.mask[0, 1], [0, 0, 1, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(w.future_mask[0, 2], [1, 1, 1] + [0] * 9)  # ped 5 to index 10
    np.testing.assert_array_equal(w.scored[0], [True, False, False, False])  # only ped 7 in all 20
    np.testing.assert_allclose(w.future[1, 0, 11], xy_of(500.0, 7.0))
    assert w.window[0, 1, 0].tolist() == [0.0, 0.0]  # masked: zero


def fake_export(calls: list[list[str]], windows: T.Windows):
    """A stand-in for `cargo run -- export-windows`: records the command, writes ``windows``."""

    def run(cmd, cwd, check):
        calls.append(cmd)
        out = Path(cmd[cmd.index("--out") + 1])
        n = windows.window.shape[1]
        scored = windows.scored.astype(np.float32)
        tensors = {name: torch.from_numpy(np.ascontiguousarray(value)) for name, value in (
            ("window", windows.window), ("mask", windows.mask), ("future", windows.future),
            ("future_mask", windows.future_mask), ("scored", scored))}
        write_safetensors(out, tensors, {"dataset": "eth_ucy", "profile": "xy", "t_obs": "8", "t_pred": "12",
                                         "n_max": str(n), "min_scored": "0", "dropped_agents": "0"})
        return subprocess.CompletedProcess(cmd, 0)

    return run


def test_eth_ucy_windows_are_the_engines_export_cached_per_scene(tmp_path, monkeypatch):
    calls: list[list[str]] = []
    monkeypatch.setattr(T.subprocess, "run", fake_export(calls, tiny_windows()))
    data = tmp_path / "data" / "eth_ucy"
    cache = tmp_path / "windows"
    w, meta = T.exported_windows("eth_ucy", "train", 4, cache, data, "hotel")
    assert meta["dataset"] == "eth_ucy" and meta["profile"] == "xy"
    cmd = calls[0]
    assert cmd[:5] == ["cargo", "run", "--release", "--quiet", "--"]
    assert cmd[cmd.index("--dataset") + 1] == "eth_ucy"
    assert cmd[cmd.index("--scene") + 1] == "hotel"
    assert cmd[cmd.index("--min-scored") + 1] == "0"
    assert cmd[cmd.index("--split") + 1] == "train"
    assert cmd[cmd.index("--n-max") + 1] == "4"
    assert cmd[cmd.index("--data") + 1] == str(data)
    assert Path(cmd[cmd.index("--out") + 1]).name == "eth_ucy_hotel_train_n4_min0.safetensors"
    want = tiny_windows()
    for name in ("window", "mask", "future", "future_mask"):
        np.testing.assert_array_equal(getattr(w, name), getattr(want, name))
    np.testing.assert_array_equal(w.seen, [3, 3])  # agents in the observed frames, from the mask
    # Cached: the same split again runs nothing; another scene or split is its own file.
    T.exported_windows("eth_ucy", "train", 4, cache, data, "hotel")
    assert len(calls) == 1
    T.exported_windows("eth_ucy", "val", 4, cache, data, "hotel")
    T.exported_windows("eth_ucy", "train", 4, cache, data, "zara1")
    assert len(calls) == 3 and calls[2][calls[2].index("--scene") + 1] == "zara1"
    with pytest.raises(ValueError, match="scene"):
        T.exported_windows("eth_ucy", "test", 4, cache, data)


def test_train_one_reads_eth_ucy_train_and_val_from_the_export_and_never_test(tmp_path, monkeypatch):
    calls: list[list[str]] = []
    monkeypatch.setattr(T.subprocess, "run", fake_export(calls, tiny_windows()))
    seen = {}

    def fake_train_agent(args, train, val, profile, t_obs, t_pred, min_scored, held_out, name):
        seen.update(train=len(train), val=len(val), profile=profile, t=(t_obs, t_pred), min_scored=min_scored,
                    held_out=held_out, name=name)
        return 0

    monkeypatch.setattr(T, "train_agent", fake_train_agent)
    monkeypatch.setattr(T.torch, "set_num_threads", lambda n: None)  # leave the test process's threads alone
    args = T.parse_args(["--scene", "univ", "--n-max", "4", "--data", str(tmp_path / "root"),
                         "--windows-dir", str(tmp_path / "cache"), "--out", str(tmp_path / "m.safetensors")])
    assert T.train_one(args) == 0
    splits = [c[c.index("--split") + 1] for c in calls]
    assert splits == ["train", "val"]
    assert all(c[c.index("--data") + 1] == str((tmp_path / "root" / "eth_ucy").resolve()) for c in calls)
    # Val is scored as the evaluator scores: windows with at least 2 agents present in all 20 frames.
    assert seen["min_scored"] == 2 and seen["profile"] == "xy" and seen["t"] == (8, 12)
    assert seen["train"] == 2 and seen["val"] == 2 and seen["name"] == "univ"
    assert "held-out scene univ: trained on univ/train (2 windows)" in seen["held_out"]


ENGINE = Path(__file__).resolve().parents[2] / "target" / "release" / "streetcross"


def engine_exports_eth_ucy() -> bool:
    if not ENGINE.exists():
        return False
    help_text = subprocess.run([str(ENGINE), "export-windows", "--help"], capture_output=True, text=True).stdout
    return "eth_ucy" in help_text


@pytest.mark.skipif(not engine_exports_eth_ucy(), reason="no target/release/streetcross with export-windows eth_ucy")
def test_the_engines_export_of_the_tiny_table_is_the_tiny_windows(tmp_path):
    write_tiny_table(tmp_path / "hotel" / "train" / "tiny.txt")
    out = tmp_path / "tiny.safetensors"
    subprocess.run([str(ENGINE), "export-windows", "--dataset", "eth_ucy", "--scene", "hotel", "--split", "train",
                    "--min-scored", "0", "--n-max", "4", "--data", str(tmp_path), "--out", str(out)],
                   check=True, capture_output=True)
    tensors, meta = read_safetensors(out)
    assert meta["min_scored"] == "0" and meta["scene"] == "hotel"
    want = tiny_windows()
    for name in ("window", "mask", "future", "future_mask"):
        np.testing.assert_allclose(tensors[name].numpy(), getattr(want, name), rtol=0, atol=1e-4)
    np.testing.assert_array_equal(tensors["scored"].numpy() > 0.5, want.scored)


def test_evaluate_is_zero_for_a_perfect_predictor_and_matches_by_hand():
    w = tiny_windows()

    class Oracle(torch.nn.Module):
        def forward(self, window, mask):
            return {"mean": torch.from_numpy(w.future[: len(window)]) + shift}

    shift = 0.0
    assert T.evaluate(Oracle(), w, min_scored=1)["ade"] == 0.0
    shift = torch.tensor([3.0, 4.0])
    result = T.evaluate(Oracle(), w, min_scored=1)
    assert abs(result["ade"] - 5.0) < 1e-5 and abs(result["fde"] - 5.0) < 1e-5
    assert T.evaluate(Oracle(), w, min_scored=2)["windows"] == 0  # one scored agent only


def test_fast_conv_is_the_reference_conv():
    torch.manual_seed(0)
    config = IATCNNConfig(profile="xy", n_max=4, t_obs=8, t_pred=12, filters=16, origin="centroid")
    model = IATCNN(config)
    w = tiny_windows()
    window, mask, _, _ = T.to_tensors(w, slice(None))
    want = model(window, mask)["mean"]
    got = T.speed_up(model)(window, mask)["mean"]
    torch.testing.assert_close(got, want, rtol=1e-5, atol=1e-5)


def toy():
    torch.manual_seed(3)
    config = IATCNNConfig(profile="xy", n_max=4, t_obs=8, t_pred=12, filters=16, kernel=5, origin="centroid")
    model = T.speed_up(IATCNN(config))
    w = tiny_windows()
    return model, w


def test_one_training_step_reduces_the_loss():
    model, w = toy()
    loss_fn = MotionLoss("xy")
    optimizer = torch.optim.Adam(list(model.parameters()) + list(loss_fn.parameters()), lr=5e-4)
    batch = T.to_tensors(w, slice(None))
    with torch.no_grad():
        before = loss_fn(model(batch[0], batch[1]), batch[2], batch[3])["loss"].item()
    T.train_step(model, loss_fn, optimizer, *batch, clip=1.0)
    with torch.no_grad():
        after = loss_fn(model(batch[0], batch[1]), batch[2], batch[3])["loss"].item()
    assert after < before


def test_rotation_keeps_masked_entries_zero_and_distances():
    w = tiny_windows()
    window, mask, future, _ = T.to_tensors(w, slice(None))
    rw, rf = T.rotate(window, future, torch.Generator().manual_seed(0))
    assert torch.all(rw[mask < 0.5] == 0)
    torch.testing.assert_close(rw.norm(dim=-1), window.norm(dim=-1))
    torch.testing.assert_close(rf.norm(dim=-1), future.norm(dim=-1))


def test_export_writes_f16_with_a_parsing_config(tmp_path):
    model, w = toy()
    path = tmp_path / "sub" / "m.safetensors"
    T.export(model, path, "toy run, val ADE 1.0")
    tensors, metadata = read_safetensors(path)
    config = config_from_json(metadata["config"])
    assert config.trained_on == "toy run, val ADE 1.0"
    assert config.origin == "centroid" and config.n_max == 4 and config.residual
    assert json.loads(metadata["config"])["network"] == "ia_tcnn"
    assert all(t.dtype == torch.float16 for t in tensors.values())
    assert set(tensors) == set(model.state_dict())
    loaded = load_weights(path)
    window, mask, _, _ = T.to_tensors(w, slice(None))
    torch.testing.assert_close(loaded(window, mask)["mean"], model(window, mask)["mean"], rtol=0, atol=0.05)


# --------------------------------------------------------------------------
# agent frame


def agent_config(**overrides) -> IATCNNConfig:
    base = {"profile": "xy", "n_max": 4, "t_obs": 8, "t_pred": 12, "kernel": 5, "filters": 8,
            "frame": "agent", "neighbours": 2, "residual_base": "constant_velocity"}
    return IATCNNConfig(**{**base, **overrides})


def test_ego_samples_are_the_models_own_views_and_targets_in_the_ego_frame():
    w = tiny_windows()
    config = agent_config()
    egos = T.ego_set(w, config, min_scored=1)
    seen_with_future = ((w.mask > 0.5).any(-1) & (w.future_mask > 0.5).any(-1)).sum()
    assert len(egos) == seen_with_future
    torch.manual_seed(0)
    model = IATCNN(config)
    with torch.no_grad():
        ego_mean = T.ego_forward(model, egos.input, egos.base)["mean"]
        caller = model(torch.from_numpy(w.window), torch.from_numpy(w.mask))["mean"]
    # The first ego is window 0's slot 0 (ped 7), which walks along +x (heading 0): its
    # ego-frame mean plus its last position is the model's caller-frame mean.
    last = torch.from_numpy(w.window[0, 0, -1])
    torch.testing.assert_close(ego_mean[0] + last, caller[0, 0], rtol=1e-5, atol=1e-5)
    # Targets: ped 7's future relative to its last position, along its heading.
    want = torch.from_numpy(w.future[0, 0]) - last
    torch.testing.assert_close(egos.target[0], want, rtol=1e-5, atol=1e-5)


def test_augmentation_without_jitter_only_mirrors_and_recomputes_the_same_base():
    w = tiny_windows()
    config = agent_config()
    egos = T.ego_set(w, config, min_scored=1)
    args = type("A", (), {"turn_jitter": 0.0, "scale_jitter": 0.0, "noise": 0.0})()
    x, base, target = T.augment_egos(egos.input, egos.target, config, torch.Generator().manual_seed(3), args)
    torch.testing.assert_close(x.abs(), egos.input.abs())
    torch.testing.assert_close(base.abs(), egos.base.abs())
    torch.testing.assert_close(target.abs(), egos.target.abs())
    # With noise the ego's last position is still the origin (the view is re-centred).
    args.noise = 0.1
    x, _, _ = T.augment_egos(egos.input, egos.target, config, torch.Generator().manual_seed(3), args)
    per_slot = config.features + 1
    last = x[:, config.t_obs - 1, :2]
    valid_last = x[:, config.t_obs - 1, config.features] > 0.5
    assert last[valid_last].abs().max() < 1e-6
    assert x.shape[-1] == (config.neighbours + 1) * per_slot


def test_agent_training_writes_an_agent_frame_file_the_engine_can_load(tmp_path, monkeypatch):
    w = tiny_windows()
    out = tmp_path / "agent.safetensors"
    args = T.parse_args(["--scene", "eth", "--n-max", "4", "--filters", "8", "--kernel", "5", "--epochs", "2",
                         "--neighbours", "2", "--batch", "2", "--ade-weight", "1", "--lr-schedule", "cosine",
                         "--out", str(out)])
    assert args.frame == "agent"
    code = T.train_agent(args, w, w, "xy", 8, 12, 1, "tiny table", "tiny")
    assert code == 0
    _, meta = read_safetensors(out)
    config = config_from_json(meta["config"])
    assert config.frame == "agent" and config.neighbours == 2 and config.kernel == 5
    model = load_weights(out)
    assert tuple(model.head.weight.shape) == (6, 8)
