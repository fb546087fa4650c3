"""AtteNet preprocessing (SPEC section 2): decode, resize, centre crop (or pad), normalise.

The reference of ``fit: "crop"`` (the default) is torchvision's
``Resize(resize, antialias=True)`` + ``CenterCrop(size)`` +
``Normalize(mean, std)`` on a [0, 1] float image, written out with plain
torch calls so nothing depends on torchvision:

1. ``load_image``: PIL ``Image.open(p).convert("RGB")`` -> uint8 [H, W, 3]
   (grayscale replicated to r = g = b, alpha dropped without compositing,
   palette expanded).
2. ``x = pixels / 255`` (float), NCHW.
3. ``resized_size``: the shorter side becomes ``resize``, the longer
   ``int(resize * long / short)`` (== ``resize * long // short``); a square
   image becomes resize x resize.
4. ``torch.nn.functional.interpolate(x, (new_h, new_w), mode="bilinear",
   antialias=True, align_corners=False)``. ``triangle_weights`` spells out
   what that computes (a separable triangle filter); tools/README.md has the
   formulas and tools/tests/test_preprocess.py checks them against torch.
5. ``crop_offsets``: top = round((new_h - size) / 2), left likewise, with
   Python's round (half to even, as torchvision's ``center_crop``).
6. ``(x - mean) / std`` per channel, NHWC [size, size, 3].

``fit: "pad"`` (SPEC's extension, for tight crops of one light) replaces steps 3
to 5: ``pad_offsets`` pads the shorter side symmetrically to a square of side
max(H, W) (the extra pixel of an odd difference at the bottom / right) with the
colour ``mean`` (in [0, 1] units), then step 4 resizes that square to
size x size; ``resize`` is unused. Step 6 turns the pad into exactly zero (up to
the rounding of the filter, whose weights sum to 1). A square image is not padded.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from torch import Tensor


class PreprocessConfig(Protocol):
    """The fields preprocessing reads; an ``AtteNetConfig`` has them."""

    resize: int
    size: int
    mean: tuple[float, ...]
    std: tuple[float, ...]
    fit: str


def load_image(path: Path | str) -> np.ndarray:
    """uint8 [H, W, 3] RGB through PIL: gray replicated, alpha dropped (not composited)."""
    with Image.open(path) as image:
        return np.asarray(image.convert("RGB"), dtype=np.uint8).copy()


def resized_size(height: int, width: int, resize: int) -> tuple[int, int]:
    """(new_h, new_w): shorter side -> resize, longer -> int(resize * long / short) (torchvision's rule)."""
    if width <= height:
        return int(resize * height / width), resize
    return resize, int(resize * width / height)


def crop_offsets(height: int, width: int, size: int) -> tuple[int, int]:
    """(top, left) of the centre size x size crop: int(round((n - size) / 2)), round half to even."""
    if height < size or width < size:
        raise ValueError(f"a {height}x{width} image cannot be cropped to {size}x{size}")
    return int(round((height - size) / 2)), int(round((width - size) / 2))


def pad_offsets(height: int, width: int) -> tuple[int, int, int, int]:
    """(top, bottom, left, right) padding to a max(H, W) square: half each side, the odd pixel at the bottom/right."""
    side = max(height, width)
    top, left = (side - height) // 2, (side - width) // 2
    return top, side - height - top, left, side - width - left


def resize_torch(image_hwc: Tensor, new_h: int, new_w: int) -> Tensor:
    """Antialiased bilinear resize of a float [H, W, C] image, through torch's interpolate (the reference)."""
    x = image_hwc.permute(2, 0, 1)[None]
    y = F.interpolate(x, size=(new_h, new_w), mode="bilinear", antialias=True, align_corners=False)
    return y[0].permute(1, 2, 0).contiguous()


def preprocess_steps(pixels: np.ndarray, config: PreprocessConfig, dtype: torch.dtype = torch.float32) -> dict[str, Tensor]:
    """The steps as NHWC tensors: ``decoded [H, W, 3]`` (the uint8 values), for ``fit: "crop"``
    ``resized [H', W', 3]`` in [0, 1], for ``fit: "pad"`` ``padded [S, S, 3]`` (S = max(H, W)) and
    ``resized [size, size, 3]`` in [0, 1], and ``image [size, size, 3]`` (normalised)."""
    if pixels.dtype != np.uint8 or pixels.ndim != 3 or pixels.shape[2] != 3:
        raise ValueError(f"expected uint8 [H, W, 3] pixels, got {pixels.dtype} {list(pixels.shape)}")
    if config.fit not in ("crop", "pad"):
        raise ValueError(f"fit must be 'crop' or 'pad', got {config.fit!r}")
    decoded = torch.from_numpy(np.array(pixels, dtype=np.uint8, copy=True)).to(dtype)
    height, width = pixels.shape[:2]
    mean = torch.tensor(config.mean, dtype=dtype)
    std = torch.tensor(config.std, dtype=dtype)
    steps = {"decoded": decoded}
    if config.fit == "pad":
        top, bottom, left, right = pad_offsets(height, width)
        padded = mean.expand(top + height + bottom, left + width + right, 3).clone()
        padded[top : top + height, left : left + width] = decoded / 255
        steps["padded"] = padded
        crop = steps["resized"] = resize_torch(padded, config.size, config.size)
    else:
        new_h, new_w = resized_size(height, width, config.resize)
        resized = steps["resized"] = resize_torch(decoded / 255, new_h, new_w)
        top, left = crop_offsets(new_h, new_w, config.size)
        crop = resized[top : top + config.size, left : left + config.size]
    steps["image"] = ((crop - mean) / std).contiguous()
    return steps


def preprocess(pixels: np.ndarray, config: PreprocessConfig) -> Tensor:
    """float32 [size, size, 3], normalised, NHWC: AtteNet's input for one image."""
    return preprocess_steps(pixels, config)["image"]


# --------------------------------------------------------------------------
# The resize written as formulas (what the Rust engine implements); checked
# against torch in tools/tests/test_preprocess.py.


def triangle(x: float) -> float:
    """Bilinear's filter: max(0, 1 - |x|)."""
    x = abs(x)
    return 1.0 - x if x < 1.0 else 0.0


def triangle_weights(in_size: int, out_size: int) -> list[tuple[int, np.ndarray]]:
    """For each output index i: (xmin, weights) with out[i] = sum_j weights[j] * in[xmin + j].

    scale = in / out, support = max(scale, 1), center = (i + 0.5) * scale,
    xmin = max(floor(center - support + 0.5), 0),
    xmax = min(floor(center + support + 0.5), in),
    w_j = triangle((j - center + 0.5) / max(scale, 1)) for j in xmin..xmax-1,
    normalised to sum 1.
    """
    scale = in_size / out_size
    support = max(scale, 1.0)
    taps = []
    for i in range(out_size):
        center = (i + 0.5) * scale
        xmin = max(math.floor(center - support + 0.5), 0)
        xmax = min(math.floor(center + support + 0.5), in_size)
        w = np.array([triangle((j - center + 0.5) / support) for j in range(xmin, xmax)])
        taps.append((xmin, w / w.sum()))
    return taps


def weight_matrix(in_size: int, out_size: int) -> np.ndarray:
    """The [out, in] matrix of ``triangle_weights``."""
    m = np.zeros((out_size, in_size))
    for i, (xmin, w) in enumerate(triangle_weights(in_size, out_size)):
        m[i, xmin : xmin + len(w)] = w
    return m


def resize_formula(image_hwc: np.ndarray, new_h: int, new_w: int) -> np.ndarray:
    """The same resize as ``resize_torch`` from the formulas, in float64: along the width, then the height."""
    wy = weight_matrix(image_hwc.shape[0], new_h)
    wx = weight_matrix(image_hwc.shape[1], new_w)
    columns = np.einsum("xw,hwc->hxc", wx, image_hwc.astype(np.float64))
    return np.einsum("yh,hxc->yxc", wy, columns)
