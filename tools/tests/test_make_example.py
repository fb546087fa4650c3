"""The shipped example: window builder, start choice, and byte-identical output."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import make_example
from streetcross_ref import IATCNNConfig, read_safetensors, reference_outputs

TOOLS = Path(__file__).resolve().parent.parent
COMMITTED = TOOLS.parent / "weights" / "example"

# frame, ped, x, y. Inside frames 10..40: ped 9 and ped 5 first seen at 10
# (tie: 5 first), ped 7 and ped 3 at 20 (tie: 3 first), ped 1 at 40 only.
# Ped 5 has a gap at 20-30; ped 2 is only seen outside the window.
HAND_TABLE = np.array([
    [0, 2, 99.0, 99.0],
    [10, 9, 1.0, 1.5],
    [10, 5, 2.0, 2.5],
    [20, 9, 1.1, 1.6],
    [20, 7, -3.0, 4.0],
    [20, 3, 5.0, -6.0],
    [30, 9, 1.2, 1.7],
    [30, 3, 5.1, -6.1],
    [40, 9, 1.3, 1.8],
    [40, 5, 2.3, 2.8],
    [40, 1, 0.5, 0.25],
    [50, 2, 98.0, 98.0],
], dtype=np.float64)
FRAMES = np.array([10.0, 20.0, 30.0, 40.0])


def test_slots_follow_first_detection_then_ped_id():
    w = make_example.build_window(HAND_TABLE, FRAMES, n_max=8)
    assert w.ped_ids == (5.0, 9.0, 3.0, 7.0, 1.0)
    assert w.dropped == 0 and w.agents == 5
    assert w.window.shape == (8, 4, 2) and w.window.dtype == np.float32
    assert w.mask.shape == (8, 4) and w.mask.dtype == np.float32
    expected_mask = [
        [1, 0, 0, 1],  # ped 5: gap
        [1, 1, 1, 1],  # ped 9
        [0, 1, 1, 0],  # ped 3: appears at 20, gone at 40
        [0, 1, 0, 0],  # ped 7
        [0, 0, 0, 1],  # ped 1
        [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0],
    ]
    np.testing.assert_array_equal(w.mask, np.array(expected_mask, dtype=np.float32))
    np.testing.assert_array_equal(w.window[0], np.float32([[2.0, 2.5], [0, 0], [0, 0], [2.3, 2.8]]))
    np.testing.assert_array_equal(w.window[1], np.float32([[1.0, 1.5], [1.1, 1.6], [1.2, 1.7], [1.3, 1.8]]))
    np.testing.assert_array_equal(w.window[2], np.float32([[0, 0], [5.0, -6.0], [5.1, -6.1], [0, 0]]))
    np.testing.assert_array_equal(w.window[4], np.float32([[0, 0], [0, 0], [0, 0], [0.5, 0.25]]))
    assert not w.window[w.mask == 0].any()  # masked values are exactly 0
    assert not (w.window == 99.0).any() and not (w.window == 98.0).any()


def test_row_order_does_not_matter():
    shuffled = HAND_TABLE[np.random.default_rng(0).permutation(len(HAND_TABLE))]
    a = make_example.build_window(HAND_TABLE, FRAMES, n_max=8)
    b = make_example.build_window(shuffled, FRAMES, n_max=8)
    assert a.ped_ids == b.ped_ids
    np.testing.assert_array_equal(a.window, b.window)
    np.testing.assert_array_equal(a.mask, b.mask)


def test_agents_beyond_n_max_are_dropped_and_counted():
    w = make_example.build_window(HAND_TABLE, FRAMES, n_max=2)
    assert w.ped_ids == (5.0, 9.0) and w.dropped == 3
    assert w.window.shape == (2, 4, 2)


def test_duplicate_row_is_refused():
    table = np.vstack([HAND_TABLE, [[20, 9, 0.0, 0.0]]])
    with pytest.raises(ValueError, match="two rows"):
        make_example.build_window(table, FRAMES, n_max=8)


def test_observation_frames_are_consecutive_distinct_ids():
    table = np.array([[f, 1, 0, 0] for f in (10, 10, 20, 50, 60, 70)], dtype=np.float64)
    np.testing.assert_array_equal(make_example.observation_frames(table, 20.0, 3), [20, 50, 60])
    with pytest.raises(ValueError):
        make_example.observation_frames(table, 30.0, 3)  # not a frame id
    with pytest.raises(ValueError):
        make_example.observation_frames(table, 60.0, 3)  # runs off the end


def synthetic_table(frames: int = 80) -> np.ndarray:
    """Regular frames 0, 10, ...; a crowd of 6 in frames 20..40 and 60..70, 2 people elsewhere; a gap at 50."""
    rows = []
    for i in range(frames):
        frame = 10 * i + (100 if i >= 50 else 0)
        crowd = 20 <= i < 40 or 60 <= i < 70
        for ped in range(6 if crowd else 2):
            pid = ped + (100 if crowd else 0) + (1000 if i >= 60 else 0)
            rows.append([frame, pid, 0.1 * i + ped, 0.05 * i - ped])
    return np.array(rows, dtype=np.float64)


def test_starts_are_crowded_regular_and_separated():
    table = synthetic_table()
    starts = make_example.choose_starts(table, count=2, t_obs=8, min_agents=5)
    frames = np.unique(table[:, 0])
    for start in starts:
        window_frames = make_example.observation_frames(table, start, 8)
        assert np.all(np.diff(window_frames) == 10)
        assert make_example.build_window(table, window_frames, 64).agents >= 5
    index = [int(np.searchsorted(frames, s)) for s in starts]
    assert index[1] - index[0] >= 8
    with pytest.raises(ValueError):
        make_example.choose_starts(table, count=2, t_obs=8, min_agents=20)


def test_small_example_is_deterministic_and_matches_the_reference(tmp_path):
    data = tmp_path / "scene.txt"
    data.write_text("".join(f"{int(f)}\t{p:.1f}\t{x}\t{y}\n" for f, p, x, y in synthetic_table()))
    config = make_example.example_config(n_max=8, filters=8, kernel=4)
    runs = []
    for name in ("a", "b"):
        paths, starts, _ = make_example.make_example(tmp_path / name, data, config=config, batch=2)
        runs.append({p.name: p.read_bytes() for p in paths})
    assert runs[0] == runs[1]
    assert set(runs[0]) == {"ia_tcnn_xy_eth.safetensors", "eth_scenes.io.safetensors", "README.md"}

    weights, weights_meta = read_safetensors(tmp_path / "a" / "ia_tcnn_xy_eth.safetensors")
    assert all(t.dtype == torch.float16 for t in weights.values())
    assert IATCNNConfig.from_json(weights_meta["config"]) == config
    io, io_meta = read_safetensors(tmp_path / "a" / "eth_scenes.io.safetensors")
    assert io_meta == {
        "case": "eth_scenes",
        "source": f"ETH scene.txt (Pellegrini et al., ICCV 2009), frames {', '.join(f'{s:g}' for s in starts)}",
        "weights": "ia_tcnn_xy_eth.safetensors",
    }
    assert io["window"].shape == (2, 8, 8, 2) and io["mask"].shape == (2, 8, 8)
    again = reference_outputs(config, weights, io["window"], io["mask"])
    for name, tensor in again.items():
        assert torch.equal(io[name], tensor), name


@pytest.mark.skipif(not make_example.DEFAULT_DATA.exists(), reason="ETH data not available")
def test_shipped_example_is_what_the_script_writes(tmp_path):
    """A fresh process writes the committed files byte for byte (regenerate after changing the script)."""
    subprocess.run(
        [sys.executable, str(TOOLS / "make_example.py"), "--out-dir", str(tmp_path)], check=True, capture_output=True
    )
    for name in ("ia_tcnn_xy_eth.safetensors", "eth_scenes.io.safetensors", "README.md"):
        assert (tmp_path / name).read_bytes() == (COMMITTED / name).read_bytes(), name
    config = json.loads(read_safetensors(tmp_path / "ia_tcnn_xy_eth.safetensors")[1]["config"])
    assert config["trained_on"].startswith("untrained example: random init, seed 2026")
    assert (tmp_path / "ia_tcnn_xy_eth.safetensors").stat().st_size < 5 * 1024 * 1024
