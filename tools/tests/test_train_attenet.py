"""The traffic-light trainer: the shared val rule, meaning-preserving augmentation, the ablation's networks, export."""

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import train_attenet as T  # noqa: E402
from streetcross_ref.attenet import AtteNet  # noqa: E402
from streetcross_ref.config import AtteNetConfig  # noqa: E402
from streetcross_ref.files import load_weights  # noqa: E402

DATA = Path(__file__).resolve().parents[3] / "shared/data" / T.DATA_SUBDIR


def small_config() -> AtteNetConfig:
    return AtteNetConfig(width=0.125, units=(1, 1, 1, 1), size=32, resize=32, mean=(0.5, 0.5, 0.5), std=(0.25, 0.25, 0.25),
                         fit="pad", classes=T.CLASSES)


def test_val_rule_on_a_made_up_folder(tmp_path):
    """Every 5th byte-sorted name of each training class is val; test is its own folder."""
    for name in T.CLASSES:
        (tmp_path / "training" / name).mkdir(parents=True)
        (tmp_path / "test" / name).mkdir(parents=True)
        for i in range(11):
            (tmp_path / "training" / name / f"{i:02d}.jpg").write_bytes(b"")
        (tmp_path / "test" / name / "t.jpg").write_bytes(b"")
    val = T.list_split(tmp_path, "val")
    train = T.list_split(tmp_path, "train")
    assert sorted(p.path.name for p in val if p.label == 0) == ["00.jpg", "05.jpg", "10.jpg"]
    assert len(val) == 9 and len(train) == 24
    assert not {p.path for p in val} & {p.path for p in train}
    assert len(T.list_split(tmp_path, "test")) == 3


@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data/traffic_lights is absent")
def test_val_rule_counts_on_the_real_photos():
    """training: red 723, yellow 35, green 429 -> val 145 / 7 / 86 (the counts eval-lights uses too)."""
    val = T.list_split(DATA, "val")
    counts = [sum(p.label == i for p in val) for i in range(3)]
    assert dict(zip(T.CLASSES, counts)) == {"red": 145, "green": 86, "yellow": 7}


def lamp_image(config: AtteNetConfig, row: int) -> torch.Tensor:
    """A dark tall light with one bright lamp in third ``row`` (0 top), preprocessed with fit pad."""
    pixels = np.full((60, 24, 3), 30, dtype=np.uint8)
    pixels[row * 20 + 4 : row * 20 + 16, 6:18] = (250, 250, 250)
    return T.preprocess(pixels, config)


def test_augmentation_keeps_the_lamp_in_its_third():
    """Brightness, blur, noise, small scale / shift / turn and a horizontal flip never move the top lamp to the bottom."""
    config = dataclasses.replace(small_config(), mean=(0.1, 0.1, 0.1))  # a dark pad, as the dark housing
    gen = torch.Generator().manual_seed(3)
    for row in (0, 2):
        x = lamp_image(config, row)[None].repeat(64, 1, 1, 1)
        y = T.augment(x, config, gen)
        assert y.shape == x.shape and torch.isfinite(y).all()
        brightest_row = y.mean(dim=3).amax(dim=2).argmax(dim=1)  # the lamp (brighter than pad and housing)
        assert ((brightest_row < config.size // 2) == (row == 0)).all()


def test_pad_is_the_mean_colour_and_zero_after_normalising():
    config = small_config()
    x = T.preprocess(np.full((40, 10, 3), 200, dtype=np.uint8), config)
    assert x.shape == (32, 32, 3)
    assert torch.allclose(x[:, 0], torch.zeros(32, 3), atol=1e-6)  # left pad column
    assert torch.allclose(x[16, 16], torch.full((3,), (200 / 255 - 0.5) / 0.25), atol=1e-5)


@pytest.mark.parametrize("variant", T.VARIANTS)
def test_every_ablation_variant_trains_one_step(variant):
    config = small_config()
    model = T.build(config, variant, dropout=0.1, seed=0)
    assert isinstance(model, AtteNet) == (variant == "attenet")
    x = torch.randn(4, config.size, config.size, 3)
    before = [p.detach().clone() for p in model.parameters()]
    loss = torch.nn.functional.cross_entropy(model(x)["logits"], torch.tensor([0, 1, 2, 0]))
    loss.backward()
    torch.optim.SGD(model.parameters(), lr=0.1).step()
    assert any(not torch.equal(a, b) for a, b in zip(before, model.parameters()))
    assert T.predict(model, x).shape == (4, 3)


def test_scores_on_a_known_confusion():
    labels = torch.tensor([0, 0, 0, 1, 1, 2])
    probs = torch.eye(3)[torch.tensor([0, 0, 1, 1, 0, 2])]
    s = T.scores(probs, labels)
    assert s["confusion"] == [[2, 1, 0], [1, 1, 0], [0, 0, 1]]
    assert s["red_as_green"] == 1 and s["errors"] == 2
    assert s["per_class"]["red"] == {"precision": 2 / 3, "recall": 2 / 3}
    assert s["accuracy"] == pytest.approx(4 / 6)


def test_export_is_an_f16_file_the_reference_reloads(tmp_path):
    config = small_config()
    model = T.build(config, "attenet", dropout=0.1, seed=0).eval()
    path = tmp_path / "lights.safetensors"
    T.export(model, config, path)
    again = load_weights(path).eval()
    assert again.config == config
    x = torch.randn(2, config.size, config.size, 3)
    assert torch.allclose(model(x)["probs"], again(x)["probs"], atol=2e-2)


def test_out_is_refused_for_a_variant_the_engine_does_not_run():
    with pytest.raises(SystemExit):
        T.main(["--variant", "plain", "--out", "x.safetensors"])


def test_epoch_order_repeats_yellow():
    labels = torch.tensor([0, 1, 2, 2, 0])
    order = T.epoch_order(labels, torch.Generator().manual_seed(0), yellow_repeat=3)
    assert len(order) == 5 + 2 * 2
    assert int((labels[order] == 2).sum()) == 6


def test_args_defaults():
    args = T.parse_args([])
    assert isinstance(args, argparse.Namespace) and args.variant == "attenet" and args.size == 64
