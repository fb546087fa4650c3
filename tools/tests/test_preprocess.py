"""AtteNet preprocessing: decode, the resize formulas against torch, centre crop, pad, goldens."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

import export_weights
from streetcross_ref import read_safetensors
from streetcross_ref.config import AtteNetConfig, ConfigError
from streetcross_ref.preprocess import (
    crop_offsets,
    load_image,
    pad_offsets,
    preprocess,
    preprocess_steps,
    resize_formula,
    resize_torch,
    resized_size,
    triangle_weights,
    weight_matrix,
)

GOLDEN = Path(__file__).resolve().parent.parent.parent / "tests" / "golden"
DATA_ROOT = export_weights.default_data_root()
CONFIG = export_weights.attenet_case(export_weights.PREPROCESS_CONFIG_CASE).build_config()
# (in_h, in_w, out_h, out_w): up-, down- and mixed scales, odd sizes, extreme ratios.
GEOMETRIES = [
    (40, 19, 151, 72), (300, 400, 72, 96), (90, 120, 72, 96), (130, 90, 104, 72), (7, 5, 3, 2),
    (5, 7, 13, 17), (100, 100, 72, 72), (64, 64, 64, 64), (33, 200, 72, 436), (1000, 30, 2400, 72),
    (31, 17, 30, 16), (1, 9, 4, 3), (256, 256, 1, 1),
]


def test_resized_size_follows_torchvision():
    assert resized_size(40, 19, 72) == (151, 72)  # int(72 * 40 / 19) = int(151.58)
    assert resized_size(300, 400, 72) == (72, 96)
    assert resized_size(130, 90, 72) == (104, 72)
    assert resized_size(50, 50, 72) == (72, 72)
    assert resized_size(480, 640, 256) == (256, 341)  # int(341.33)
    for h in range(1, 200):
        for w in (1, 7, 19, 64, 199):
            new_h, new_w = resized_size(h, w, 72)
            short, long_ = sorted((h, w))
            assert min(new_h, new_w) == 72 and max(new_h, new_w) == 72 * long_ // short


def test_crop_offsets_round_half_to_even():
    assert crop_offsets(151, 72, 64) == (44, 4)  # 43.5 -> 44
    assert crop_offsets(109, 72, 64) == (22, 4)  # 22.5 -> 22
    assert crop_offsets(162, 72, 64) == (49, 4)
    assert crop_offsets(72, 96, 64) == (4, 16)
    assert crop_offsets(65, 64, 64) == (0, 0)  # 0.5 -> 0
    assert crop_offsets(67, 64, 64) == (2, 0)  # 1.5 -> 2
    for n in range(64, 300):
        q, odd = divmod(n - 64, 2)
        assert crop_offsets(n, n, 64) == (q + (odd and q % 2),) * 2
    with pytest.raises(ValueError):
        crop_offsets(63, 100, 64)


@pytest.mark.parametrize("geometry", GEOMETRIES, ids=lambda g: "{}x{}->{}x{}".format(*g))
def test_the_triangle_filter_formula_is_torchs_antialiased_bilinear(geometry):
    h, w, new_h, new_w = geometry
    x = np.random.default_rng(h * 1000 + w).random((h, w, 3))
    want = resize_torch(torch.from_numpy(x), new_h, new_w).numpy()  # float64 torch
    got = resize_formula(x, new_h, new_w)
    assert np.abs(got - want).max() <= 1e-12  # measured: <= 8e-16


def test_upscaling_is_plain_bilinear():
    """Per axis, an upscale with antialias is torch's ordinary bilinear (edge pixels replicated)."""
    x = torch.from_numpy(np.random.default_rng(3).random((1, 3, 19, 40)))
    for size in ((72, 151), (20, 151), (19, 41)):
        aa = torch.nn.functional.interpolate(x, size=size, mode="bilinear", antialias=True, align_corners=False)
        plain = torch.nn.functional.interpolate(x, size=size, mode="bilinear", antialias=False, align_corners=False)
        assert (aa - plain).abs().max() <= 1e-12


def test_weights_are_a_partition_of_unity_with_the_stated_taps():
    for n_in, n_out in ((19, 72), (400, 96), (5, 2), (9, 3)):
        m = weight_matrix(n_in, n_out)
        np.testing.assert_allclose(m.sum(axis=1), 1.0, rtol=0, atol=1e-15)
        assert (m >= 0).all()
        scale = n_in / n_out
        for i, (xmin, w) in enumerate(triangle_weights(n_in, n_out)):
            center = (i + 0.5) * scale
            assert xmin == max(int(center - max(scale, 1) + 0.5), 0)
            assert xmin + len(w) == min(int(center + max(scale, 1) + 0.5), n_in)


def float32_weight_matrix(n_in: int, n_out: int) -> np.ndarray:
    """The formula evaluated in float32 arithmetic, as torch's float32 kernel does."""
    f = np.float32
    scale = f(f(n_in) / f(n_out))
    support = scale if scale >= 1 else f(1)
    m = np.zeros((n_out, n_in), np.float32)
    for i in range(n_out):
        center = f(scale * f(f(i) + f(0.5)))
        xmin = max(int(f(center - support + f(0.5))), 0)
        xmax = min(int(f(center + support + f(0.5))), n_in)
        w = np.array([max(f(0), f(1) - abs(f(f(f(j) - center + f(0.5)) / support))) for j in range(xmin, xmax)])
        m[i, xmin:xmax] = w / w.sum(dtype=np.float32)
    return m


@pytest.mark.parametrize("geometry", GEOMETRIES[:10], ids=lambda g: "{}x{}->{}x{}".format(*g))
def test_torch_float32_differs_from_the_formula_only_by_float32_weights(geometry):
    """torch's float32 kernel computes scale, centres and weights in float32: at a 33x
    upscale that moves the output by up to 4e-5; the float64 formula is the golden truth."""
    h, w, new_h, new_w = geometry
    x = np.random.default_rng(h * 1000 + w).random((h, w, 3)).astype(np.float32)
    torch32 = resize_torch(torch.from_numpy(x), new_h, new_w).numpy()
    exact = resize_formula(x, new_h, new_w)
    assert np.abs(torch32 - exact).max() <= 5e-5
    wy, wx = float32_weight_matrix(h, new_h).astype(np.float64), float32_weight_matrix(w, new_w).astype(np.float64)
    emulated = np.einsum("yh,hxc->yxc", wy, np.einsum("xw,hwc->hxc", wx, x.astype(np.float64)))
    assert np.abs(torch32 - emulated).max() <= 5e-7


def test_float32_pipeline_is_within_5e5_of_the_float64_golden_path():
    pixels = np.asarray(export_weights.synthetic_images()["scene_rgb.png"])
    f32 = preprocess_steps(pixels, CONFIG)
    f64 = preprocess_steps(pixels, CONFIG, dtype=torch.float64)
    assert f32["image"].dtype == torch.float32 and f32["image"].shape == (64, 64, 3)
    assert (f32["image"].double() - f64["image"]).abs().max() < 5e-5  # float32 weights; measured 1.9e-5
    assert torch.equal(preprocess(pixels, CONFIG), f32["image"])


def test_crop_and_normalise_follow_the_resize():
    pixels = np.random.default_rng(1).integers(0, 256, (45, 31, 3), dtype=np.uint8)
    config = AtteNetConfig(resize=40, size=33, mean=(0.1, 0.2, 0.3), std=(0.5, 0.25, 2.0))
    steps = preprocess_steps(pixels, config, dtype=torch.float64)
    assert steps["resized"].shape == (58, 40, 3)  # int(40 * 45 / 31)
    top, left = crop_offsets(58, 40, 33)
    assert (top, left) == (12, 4)  # 12.5 -> 12, 3.5 -> 4
    crop = resize_formula(pixels / 255.0, 58, 40)[top : top + 33, left : left + 33]
    want = (crop - np.array(config.mean)) / np.array(config.std)
    np.testing.assert_allclose(steps["image"].numpy(), want, rtol=0, atol=1e-12)


def test_load_image_replicates_gray_and_drops_alpha(tmp_path):
    gray = np.arange(12, dtype=np.uint8).reshape(3, 4) * 20
    Image.fromarray(gray, mode="L").save(tmp_path / "g.png")
    assert np.array_equal(load_image(tmp_path / "g.png"), np.repeat(gray[..., None], 3, axis=2))
    rgba = np.random.default_rng(0).integers(0, 256, (5, 6, 4), dtype=np.uint8)
    rgba[0, 0, 3] = 0
    Image.fromarray(rgba, mode="RGBA").save(tmp_path / "a.png")
    decoded = load_image(tmp_path / "a.png")
    assert decoded.dtype == np.uint8 and np.array_equal(decoded, rgba[..., :3])  # not composited


def test_committed_images_are_the_generator_output():
    for name, image in export_weights.synthetic_images().items():
        path = GOLDEN / "images" / name
        assert path.stat().st_size < export_weights.IMAGE_SIZE_LIMIT
        with Image.open(path) as committed:
            assert committed.mode == image.mode and committed.size == image.size
            assert np.array_equal(np.asarray(committed), np.asarray(image)), name
    sizes = {name: image.size for name, image in export_weights.synthetic_images().items()}
    assert sizes == {"scene_rgb.png": (400, 300), "scene_gray.png": (120, 90), "scene_rgba.png": (90, 130)}
    alpha = np.asarray(export_weights.synthetic_images()["scene_rgba.png"])[..., 3]
    assert alpha.min() == 0 and alpha.max() == 255 and len(np.unique(alpha)) > 50


@pytest.mark.parametrize("case", export_weights.PREPROCESS_CASES, ids=lambda case: case[0])
def test_committed_preprocess_goldens_match_the_reference(case):
    name, root, source = case
    base = DATA_ROOT if root == export_weights.DATA else GOLDEN / "images"
    if not (base / source).exists():
        pytest.skip(f"{base / source} not available")
    tensors, metadata = read_safetensors(GOLDEN / f"preprocess_{name}.safetensors")
    assert metadata == {
        "source": source, "root": root, "resize": "72", "size": "64",
        "mean": json.dumps([0.485, 0.456, 0.406]), "std": json.dumps([0.229, 0.224, 0.225]),
    }
    pixels = load_image(base / source)
    assert set(tensors) == {"decoded", "resized", "image"}
    assert all(t.dtype == torch.float32 for t in tensors.values())
    assert torch.equal(tensors["decoded"], torch.from_numpy(pixels).float())
    expected = export_weights.preprocess_golden(pixels, CONFIG)
    for key, tensor in expected.items():
        assert torch.equal(tensors[key], tensor), key
    # and the formulas alone reproduce them
    h, w = pixels.shape[:2]
    new_h, new_w = resized_size(h, w, 72)
    assert tensors["resized"].shape == (new_h, new_w, 3)
    resized = resize_formula(pixels / 255.0, new_h, new_w)
    assert np.abs(tensors["resized"].double().numpy() - resized).max() <= 1e-7
    top, left = crop_offsets(new_h, new_w, 64)
    image = (resized[top : top + 64, left : left + 64] - CONFIG.mean) / np.array(CONFIG.std)
    assert np.abs(tensors["image"].double().numpy() - image).max() <= 1e-6


def test_real_jpegs_are_upscaled_and_scenes_downscaled():
    scale = {}
    for name, root, source in export_weights.PREPROCESS_CASES:
        tensors, _ = read_safetensors(GOLDEN / f"preprocess_{name}.safetensors")
        scale[name] = tensors["resized"].shape[0] / tensors["decoded"].shape[0]
    assert all(scale[n] > 1 for n in ("jpeg_red", "jpeg_green", "jpeg_yellow"))
    assert all(scale[n] < 1 for n in ("scene_rgb", "scene_gray", "scene_rgba"))


# ---------------------------------------------------------------- fit "pad"

PAD_CONFIG = export_weights.pad_config()


def test_pad_offsets_put_the_odd_pixel_at_the_bottom_right():
    assert pad_offsets(40, 19) == (0, 0, 10, 11)
    assert pad_offsets(33, 17) == (0, 0, 8, 8)
    assert pad_offsets(20, 45) == (12, 13, 0, 0)
    assert pad_offsets(50, 50) == (0, 0, 0, 0)
    assert pad_offsets(1, 2) == (0, 1, 0, 0)


def test_fit_config_field():
    assert "fit" not in AtteNetConfig().to_dict()  # the default is not written: crop files keep their bytes
    assert PAD_CONFIG.to_dict()["fit"] == "pad"
    assert AtteNetConfig.from_dict(PAD_CONFIG.to_dict()) == PAD_CONFIG
    assert AtteNetConfig.from_dict({"format_version": 1, "network": "attenet"}).fit == "crop"
    with pytest.raises(ConfigError, match=r"fit must be one of \['crop', 'pad'\], got 'stretch'"):
        AtteNetConfig(fit="stretch")
    with pytest.raises(ConfigError, match="resize"):
        AtteNetConfig(resize=32, size=64)
    assert AtteNetConfig(resize=32, size=64, fit="pad").resize == 32  # unused with pad, still accepted


def test_pad_is_the_mean_colour_and_becomes_zero():
    pixels = np.random.default_rng(3).integers(0, 256, (33, 17, 3), dtype=np.uint8)
    steps = preprocess_steps(pixels, PAD_CONFIG, dtype=torch.float64)
    assert set(steps) == {"decoded", "padded", "resized", "image"}
    padded = steps["padded"].numpy()
    assert padded.shape == (33, 33, 3)
    np.testing.assert_array_equal(padded[:, 8:25], pixels / 255.0)
    for border in (padded[:, :8], padded[:, 25:]):
        np.testing.assert_array_equal(border, np.broadcast_to(PAD_CONFIG.mean, border.shape))
    # Output columns whose taps are all pad are zero after normalising, up to rounding.
    wx = weight_matrix(33, 64)
    pad_only = np.flatnonzero(wx[:, 8:25].sum(axis=1) == 0)
    assert len(pad_only) >= 10
    image = steps["image"].numpy()
    assert np.abs(image[:, pad_only]).max() <= 1e-12
    assert np.abs(image[:, 32]).min() > 0  # the light's pixels are kept
    # resize is unused with pad
    other = preprocess_steps(pixels, replace(PAD_CONFIG, resize=500), dtype=torch.float64)
    assert torch.equal(other["image"], steps["image"])


@pytest.mark.parametrize("case", export_weights.PAD_CASES, ids=lambda case: case[0])
def test_committed_pad_goldens_match_the_reference(case):
    name, root, source = case
    if root == export_weights.DATA and not (DATA_ROOT / source).exists():
        pytest.skip(f"{DATA_ROOT / source} not available")
    tensors, metadata = read_safetensors(GOLDEN / f"preprocess_{name}.safetensors")
    assert metadata == {
        "source": source, "root": root, "fit": "pad", "resize": "72", "size": "64",
        "mean": json.dumps([0.485, 0.456, 0.406]), "std": json.dumps([0.229, 0.224, 0.225]),
    }
    pixels = export_weights.pad_case_pixels(root, source, DATA_ROOT)
    assert set(tensors) == {"decoded", "padded", "resized", "image"}
    assert torch.equal(tensors["decoded"], torch.from_numpy(pixels).float())
    expected = export_weights.preprocess_golden(pixels, PAD_CONFIG)
    for key, tensor in expected.items():
        assert torch.equal(tensors[key], tensor), key
    # and the formulas alone reproduce them
    h, w = pixels.shape[:2]
    top, bottom, left, right = pad_offsets(h, w)
    side = max(h, w)
    padded = np.empty((side, side, 3))
    padded[:] = PAD_CONFIG.mean
    padded[top : top + h, left : left + w] = pixels / 255.0
    assert np.abs(tensors["padded"].double().numpy() - padded).max() <= 1e-7
    resized = resize_formula(padded, 64, 64)
    assert np.abs(tensors["resized"].double().numpy() - resized).max() <= 1e-7
    image = (resized - PAD_CONFIG.mean) / np.array(PAD_CONFIG.std)
    assert np.abs(tensors["image"].double().numpy() - image).max() <= 1e-6


def test_pad_goldens_cover_up_and_down_scaling_and_odd_differences():
    geometry = {}
    for name, _, _ in export_weights.PAD_CASES:
        tensors, _ = read_safetensors(GOLDEN / f"preprocess_{name}.safetensors")
        h, w = tensors["decoded"].shape[:2]
        geometry[name] = (h, w, tensors["padded"].shape[0])
    kinds = {(h > w, h < w, side < 64, side > 64, abs(h - w) % 2) for h, w, side in geometry.values()}
    assert (True, False, True, False, 1) in kinds or (True, False, True, False, 0) in kinds  # tall, upsampled
    assert (True, False, False, True, 1) in kinds  # tall, downsampled, odd difference
    assert {(False, True, True, False, 1), (False, True, False, True, 1)} <= kinds  # wide, both ways
    assert {(False, False, True, False, 0), (False, False, False, True, 0)} <= kinds  # square, both ways
