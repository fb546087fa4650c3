#!/usr/bin/env python3
"""Training of a small AtteNet on real traffic-light photos (red / green / yellow).

```
train_attenet.py [--variant attenet|plain|preact|preact_elu|preact_elu_se_fc]
                 [--width 0.25] [--units 1,1,1,1] [--size 64] [--epochs 40]
                 [--batch 64] [--lr 2e-3] [--seed 0] [--threads 2]
                 [--data DIR] [--out weights/attenet/lights.safetensors]
                 [--log L.json] [--test] [--predictions P.json]
train_attenet.py --evaluate W.safetensors [--test] [--predictions P.json]
```

Data: ``<data>/traffic_lights/udacity_mit/{training,test}/{red,yellow,green}/*.jpg``
(tight crops of one three-lamp light). The val part is held out of
``training`` by the rule ``streetcross eval-lights`` shares: within each
class folder, file names sorted by byte order, index i is val iff
``i % 5 == 0`` (stratified, 20%). The model is chosen on val only; the test
split is read once, with ``--test``, after training, and never for a choice.

Input: the config's ``fit: "pad"`` (SPEC section 2): each photo padded to a
square with the mean colour, then resized to ``size`` with the reference's
antialiased bilinear filter, exactly what the engine computes. Training
augments that image, keeping a light's meaning: brightness, contrast,
Gaussian blur, pixel noise, scale / translation / small rotation jitter,
JPEG re-compression (quality 30-70, decoded once at load) and horizontal
flip; never a hue shift or a vertical flip (the lamp order is the label).
Yellow (28 training photos after the val hold-out) is oversampled.

``--variant attenet`` trains the reference module (``streetcross_ref.AtteNet``,
the network the engine runs) and exports it (f16). The other variants are
the paper's ablation (plain ResNet, + pre-activation, + ELU, + SE with fully
connected layers), trainer-only modules trained the same way; they are
measured, not exported.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from torch import Tensor, nn

sys.path.insert(0, str(Path(__file__).resolve().parent))

from streetcross_ref.attenet import AtteNet  # noqa: E402
from streetcross_ref.config import AtteNetConfig  # noqa: E402
from streetcross_ref.files import load_weights, stored_weights, write_weights  # noqa: E402
from streetcross_ref.preprocess import load_image, preprocess  # noqa: E402

# Model class order: the data has no "off" photos, so the head has the three lit states.
CLASSES = ("red", "green", "yellow")
DATA_SUBDIR = Path("traffic_lights/udacity_mit")
VARIANTS = ("plain", "preact", "preact_elu", "preact_elu_se_fc", "attenet")
JPEG_QUALITIES = (30, 50, 70)


# --------------------------------------------------------------------------
# data


@dataclass
class Photo:
    path: Path
    label: int  # index into CLASSES


def list_split(root: Path, split: str) -> list[Photo]:
    """Photos of ``train`` | ``val`` | ``test`` (val = every 5th sorted name of each ``training`` class)."""
    folder = "test" if split == "test" else "training"
    photos = []
    for label, name in enumerate(CLASSES):
        class_dir = root / folder / name
        if not class_dir.is_dir():
            raise FileNotFoundError(f"{class_dir} is missing: expected the udacity_mit layout <split>/<class>/*.jpg")
        names = sorted((p.name for p in class_dir.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png")), key=os.fsencode)
        for i, file in enumerate(names):
            if split == "test" or (split == "val") == (i % 5 == 0):
                photos.append(Photo(class_dir / file, label))
    return photos


def jpeg_roundtrip(pixels: np.ndarray, quality: int) -> np.ndarray:
    buffer = io.BytesIO()
    Image.fromarray(pixels).save(buffer, format="JPEG", quality=quality)
    buffer.seek(0)
    return np.asarray(Image.open(buffer).convert("RGB"), dtype=np.uint8).copy()


def load_inputs(photos: list[Photo], config: AtteNetConfig, jpeg: bool) -> tuple[Tensor, Tensor]:
    """``images [n, V, size, size, 3]`` (V = 1, or 1 + the JPEG versions) through the reference preprocessing, and labels."""
    images = []
    for photo in photos:
        pixels = load_image(photo.path)
        versions = [pixels] + ([jpeg_roundtrip(pixels, q) for q in JPEG_QUALITIES] if jpeg else [])
        images.append(torch.stack([preprocess(v, config) for v in versions]))
    return torch.stack(images), torch.tensor([p.label for p in photos])


def channel_stats(photos: list[Photo]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Per-channel mean and std of the training photos' pixels, in [0, 1] (the config's normalisation)."""
    total, total_sq, count = np.zeros(3), np.zeros(3), 0
    for photo in photos:
        x = load_image(photo.path).reshape(-1, 3).astype(np.float64) / 255
        total += x.sum(0)
        total_sq += (x * x).sum(0)
        count += len(x)
    mean = total / count
    std = np.sqrt(total_sq / count - mean * mean)
    return tuple(round(float(v), 4) for v in mean), tuple(round(float(v), 4) for v in std)


# --------------------------------------------------------------------------
# augmentation (batched; the images are normalised, so the pad colour is 0)


def augment(x: Tensor, config: AtteNetConfig, generator: torch.Generator, brightness: tuple[float, float] = (0.55, 1.5)) -> Tensor:
    """Meaning-preserving jitter of ``x [B, S, S, 3]`` (normalised NHWC); returns the same shape."""
    b = x.shape[0]
    mean = torch.tensor(config.mean).view(1, 3, 1, 1)
    std = torch.tensor(config.std).view(1, 3, 1, 1)

    def u(lo: float, hi: float, *shape: int) -> Tensor:
        return torch.rand((b, *shape), generator=generator) * (hi - lo) + lo

    img = x.permute(0, 3, 1, 2) * std + mean  # [0, 1], NCHW
    # Photometric: brightness x[lo, hi] (default [0.55, 1.5]), contrast about the image mean x[0.7, 1.3].
    img = img * u(*brightness, 1, 1, 1)
    mu = img.mean(dim=(1, 2, 3), keepdim=True)
    img = ((img - mu) * u(0.7, 1.3, 1, 1, 1) + mu).clamp(0, 1)
    # Gaussian blur (sigma 0.3-1.5 px) on a third of the batch: one 5-tap separable kernel per image.
    sigma = u(0.3, 1.5)
    blur = torch.rand(b, generator=generator) < 0.33
    taps = torch.arange(-2, 3, dtype=torch.float32)
    k = torch.exp(-(taps[None] ** 2) / (2 * sigma[:, None] ** 2))
    k = k / k.sum(1, keepdim=True)
    identity = torch.zeros(5)
    identity[2] = 1
    k = torch.where(blur[:, None], k, identity[None])
    kernel = k.repeat_interleave(3, 0)  # [B * 3, 5]
    flat = img.reshape(1, b * 3, *img.shape[2:])
    flat = F.conv2d(F.pad(flat, (2, 2, 0, 0), mode="replicate"), kernel[:, None, None, :], groups=b * 3)
    flat = F.conv2d(F.pad(flat, (0, 0, 2, 2), mode="replicate"), kernel[:, None, :, None], groups=b * 3)
    img = flat.reshape(img.shape)
    # Pixel noise, std up to 0.03.
    img = (img + torch.randn(img.shape, generator=generator) * u(0, 0.03, 1, 1, 1)).clamp(0, 1)
    x = (img - mean) / std
    # Geometry: scale 0.85-1.15, shift up to 10% of the side, rotation up to 8 degrees, horizontal flip.
    scale = u(0.85, 1.15)
    angle = u(-8, 8) * math.pi / 180
    flip = torch.where(torch.rand(b, generator=generator) < 0.5, -1.0, 1.0)
    shift = u(-0.2, 0.2, 2)  # affine_grid coordinates span 2 per side
    cos, sin = torch.cos(angle) / scale, torch.sin(angle) / scale
    theta = torch.stack([torch.stack([cos * flip, -sin, shift[:, 0]], 1), torch.stack([sin * flip, cos, shift[:, 1]], 1)], 1)
    grid = F.affine_grid(theta, list(x.shape), align_corners=False)
    x = F.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return x.permute(0, 2, 3, 1).contiguous()


# --------------------------------------------------------------------------
# the ablation's trainer-only networks (the paper's AtteNet-M1..M3 at this size)


class SeFc(nn.Module):
    """SE with fully connected layers on the pooled vector (the paper's M3)."""

    def __init__(self, channels: int, hidden: int, act):
        super().__init__()
        self.fc1, self.fc2, self.act = nn.Linear(channels, hidden), nn.Linear(hidden, channels), act

    def forward(self, r: Tensor) -> Tensor:
        z = torch.sigmoid(self.fc2(self.act(self.fc1(r.mean(dim=(2, 3))))))
        return r * z[:, :, None, None]


class PostActUnit(nn.Module):
    """The original bottleneck (He et al. 2016a): conv-BN-ReLU x2, conv-BN, + shortcut, ReLU."""

    def __init__(self, c_in: int, planes: int, stride: int, eps: float):
        super().__init__()
        c_out = 4 * planes
        self.body = nn.Sequential(
            nn.Conv2d(c_in, planes, 1, bias=False), nn.BatchNorm2d(planes, eps=eps), nn.ReLU(),
            nn.Conv2d(planes, planes, 3, stride, 1, bias=False), nn.BatchNorm2d(planes, eps=eps), nn.ReLU(),
            nn.Conv2d(planes, c_out, 1, bias=False), nn.BatchNorm2d(c_out, eps=eps),
        )
        projection = c_in != c_out or stride != 1
        self.shortcut = (
            nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride, bias=False), nn.BatchNorm2d(c_out, eps=eps)) if projection else nn.Identity()
        )

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(self.shortcut(x) + self.body(x))


class PreActUnit(nn.Module):
    """AtteNet's unit with the activation and the SE as switches: ``se`` is None or ``SeFc``."""

    def __init__(self, c_in: int, planes: int, stride: int, eps: float, act, se_hidden: int | None):
        super().__init__()
        c_out = 4 * planes
        self.act = act
        self.bn1, self.bn2, self.bn3 = nn.BatchNorm2d(c_in, eps=eps), nn.BatchNorm2d(planes, eps=eps), nn.BatchNorm2d(planes, eps=eps)
        self.conv1 = nn.Conv2d(c_in, planes, 1, bias=False)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)
        self.conv3 = nn.Conv2d(planes, c_out, 1, bias=False)
        self.se = SeFc(c_out, se_hidden, act) if se_hidden else None
        projection = c_in != c_out or stride != 1
        self.shortcut = nn.Conv2d(c_in, c_out, 1, stride, bias=False) if projection else None

    def forward(self, x: Tensor) -> Tensor:
        a = self.act(self.bn1(x))
        shortcut = x if self.shortcut is None else self.shortcut(a)
        r = self.conv3(self.act(self.bn3(self.conv2(self.act(self.bn2(self.conv1(a)))))))
        return shortcut + (r if self.se is None else self.se(r))


class AblationNet(nn.Module):
    """Same stem, widths, units, pooling and head as ``AtteNet(config)``; the unit is the variant's."""

    def __init__(self, config: AtteNetConfig, variant: str, dropout: float):
        super().__init__()
        eps = config.bn_eps
        self.preact = variant != "plain"
        act = nn.ELU() if variant in ("preact_elu", "preact_elu_se_fc") else nn.ReLU()
        self.act = act
        self.stem = nn.Sequential(nn.Conv2d(3, config.stem_channels, 7, 2, 3, bias=False), nn.BatchNorm2d(config.stem_channels, eps=eps), act)
        units: list[nn.Module] = []
        for s, _u, c_in, planes, stride in config.unit_specs():
            if self.preact:
                hidden = config.se_hidden(s) if variant == "preact_elu_se_fc" else None
                units.append(PreActUnit(c_in, planes, stride, eps, act, hidden))
            else:
                units.append(PostActUnit(c_in, planes, stride, eps))
        self.units = nn.Sequential(*units)
        self.bn_final = nn.BatchNorm2d(config.out_channels, eps=eps) if self.preact else nn.Identity()
        self.dropout = dropout
        self.fc = nn.Linear(config.out_channels, config.num_classes)

    def forward(self, image: Tensor) -> dict[str, Tensor]:
        x = F.max_pool2d(self.stem(image.permute(0, 3, 1, 2)), 3, 2, 1)
        x = self.units(x)
        if self.preact:
            x = self.act(self.bn_final(x))
        logits = self.fc(F.dropout(x.mean(dim=(2, 3)), self.dropout, training=self.training))
        return {"logits": logits, "probs": torch.softmax(logits, -1)}


def build(config: AtteNetConfig, variant: str, dropout: float, seed: int) -> nn.Module:
    torch.manual_seed(seed)
    if variant == "attenet":
        return AtteNet(config, dropout=dropout)
    return AblationNet(config, variant, dropout)


# --------------------------------------------------------------------------
# training and evaluation


@torch.no_grad()
def predict(model: nn.Module, images: Tensor, batch: int = 256) -> Tensor:
    """Class probabilities ``[n, C]`` in eval mode (inference batch norm)."""
    model.eval()
    return torch.cat([model(images[i : i + batch])["probs"] for i in range(0, len(images), batch)])


def scores(probs: Tensor, labels: Tensor) -> dict:
    """Accuracy, per-class precision / recall, the confusion matrix and red read as green."""
    pred = probs.argmax(1)
    c = len(CLASSES)
    confusion = torch.zeros(c, c, dtype=torch.long)
    for t, p in zip(labels.tolist(), pred.tolist()):
        confusion[t, p] += 1
    per_class = {}
    for i, name in enumerate(CLASSES):
        tp = int(confusion[i, i])
        predicted, actual = int(confusion[:, i].sum()), int(confusion[i].sum())
        per_class[name] = {"precision": tp / predicted if predicted else float("nan"), "recall": tp / actual if actual else float("nan")}
    nll = float(F.nll_loss(torch.log(probs.clamp_min(1e-12)), labels))
    red, green = CLASSES.index("red"), CLASSES.index("green")
    return {
        "accuracy": float((pred == labels).float().mean()),
        "nll": nll,
        "per_class": per_class,
        "confusion": confusion.tolist(),
        "red_as_green": int(confusion[red, green]),
        "errors": int((pred != labels).sum()),
    }


def epoch_order(labels: Tensor, generator: torch.Generator, yellow_repeat: int) -> Tensor:
    """A shuffled epoch with every yellow photo repeated ``yellow_repeat`` times (the rare class)."""
    index = torch.arange(len(labels))
    yellow = index[labels == CLASSES.index("yellow")]
    index = torch.cat([index] + [yellow] * (yellow_repeat - 1))
    return index[torch.randperm(len(index), generator=generator)]


def train(args: argparse.Namespace, config: AtteNetConfig, train_x: Tensor, train_y: Tensor, val_x: Tensor, val_y: Tensor, out: Path | None):
    """Train ``args.variant``; returns (best model, log). The best val epoch (accuracy, then NLL) wins."""
    model = build(config, args.variant, args.dropout, args.seed)
    generator = torch.Generator().manual_seed(args.seed)
    optimizer = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    steps_per_epoch = math.ceil((len(train_y) + (args.yellow_repeat - 1) * int((train_y == 2).sum())) / args.batch)
    total = args.epochs * steps_per_epoch
    schedule = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda step: 0.5 * (1 + math.cos(math.pi * min(step, total) / total)))
    log, best, best_state = [], None, None
    start = time.time()
    for epoch in range(1, args.epochs + 1):
        model.train()
        order = epoch_order(train_y, generator, args.yellow_repeat)
        losses = []
        for i in range(0, len(order), args.batch):
            idx = order[i : i + args.batch]
            version = torch.zeros(len(idx), dtype=torch.long)
            if train_x.shape[1] > 1:  # JPEG-recompressed versions on 30% of the samples
                jpeg = torch.rand(len(idx), generator=generator) < 0.3
                version = torch.where(jpeg, torch.randint(1, train_x.shape[1], (len(idx),), generator=generator), version)
            x = augment(train_x[idx, version], config, generator, args.brightness)
            logits = model(x)["logits"]
            loss = F.cross_entropy(logits, train_y[idx], label_smoothing=args.label_smoothing)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            schedule.step()
            losses.append(loss.item())
        val = scores(predict(model, val_x), val_y)
        row = {"epoch": epoch, "train_loss": float(np.mean(losses)), "val_accuracy": val["accuracy"], "val_nll": val["nll"],
               "val_errors": val["errors"], "seconds": round(time.time() - start, 1)}
        log.append(row)
        key = (val["accuracy"], -val["nll"])
        improved = best is None or key > best
        if improved:
            best, best_state = key, {k: v.detach().clone() for k, v in model.state_dict().items()}
            if out is not None:
                export(model, config, out)
        print(f"epoch {epoch:3d}  loss {row['train_loss']:.4f}  val acc {val['accuracy']:.4f} "
              f"nll {val['nll']:.4f} errors {val['errors']}{'  *' if improved else ''}  {row['seconds']:.0f}s", flush=True)
    model.load_state_dict(best_state)
    return model.eval(), log


def export(model: nn.Module, config: AtteNetConfig, path: Path) -> None:
    """f16 weight file, written atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    write_weights(tmp, config, stored_weights(model, "f16"))
    os.replace(tmp, path)


def photo_predictions(photos: list[Photo], probs: Tensor, root: Path) -> list[dict]:
    return [
        {"photo": str(p.path.relative_to(root)), "label": CLASSES[p.label], "class": CLASSES[int(q.argmax())],
         "probs": [round(float(v), 6) for v in q]}
        for p, q in zip(photos, probs)
    ]


def default_data_root() -> Path:
    here = Path(__file__).resolve().parent
    for root in (Path("../shared/data"), here.parent.parent / "shared/data"):
        if (root / DATA_SUBDIR).is_dir():
            return root
    return Path("../shared/data")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variant", choices=VARIANTS, default="attenet")
    p.add_argument("--width", type=float, default=0.25)
    p.add_argument("--units", default="1,1,1,1")
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--weight-decay", type=float, default=5e-4)
    p.add_argument("--dropout", type=float, default=0.2)
    p.add_argument("--label-smoothing", type=float, default=0.05)
    p.add_argument("--yellow-repeat", type=int, default=6)
    p.add_argument("--brightness", type=lambda v: tuple(float(x) for x in v.split(",")), default=(0.55, 1.5),
                   help="LO,HI: the brightness jitter's range (a factor on the [0, 1] image)")
    p.add_argument("--no-jpeg", action="store_true", help="skip the JPEG re-compression augmentation")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--data", type=Path, default=None, help="folder holding traffic_lights/udacity_mit (default ../shared/data)")
    p.add_argument("--out", type=Path, default=None, help="weight file (attenet variant only); default: not written")
    p.add_argument("--log", type=Path, default=None, help="JSON log of every epoch and the final scores")
    p.add_argument("--test", action="store_true", help="after training, read the test split once and report it")
    p.add_argument("--predictions", type=Path, default=None, help="with --test: per-photo classes of the exported (f16) model, JSON")
    p.add_argument("--evaluate", type=Path, default=None, help="no training: score this weight file on val (and test with --test)")
    return p.parse_args(argv)


def light_config(args: argparse.Namespace, mean: tuple[float, ...], std: tuple[float, ...], trained_on: str) -> AtteNetConfig:
    units = tuple(int(u) for u in args.units.split(","))
    return AtteNetConfig(width=args.width, units=units, size=args.size, resize=args.size, mean=mean, std=std, fit="pad",
                         classes=CLASSES, trained_on=trained_on)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.out is not None and args.variant != "attenet":
        raise SystemExit("--out: only --variant attenet is a network the engine runs")
    root = (args.data or default_data_root()) / DATA_SUBDIR
    if args.evaluate is not None:
        return evaluate_file(args, root)
    train_photos, val_photos = list_split(root, "train"), list_split(root, "val")
    mean, std = channel_stats(train_photos)
    trained_on = (f"udacity_mit traffic lights, training split minus val (every 5th name per class); "
                  f"train_attenet.py --variant {args.variant} --width {args.width} --units {args.units} --size {args.size} "
                  f"--epochs {args.epochs} --brightness {args.brightness[0]},{args.brightness[1]} --seed {args.seed}")
    config = light_config(args, mean, std, trained_on)
    t0 = time.time()
    train_x, train_y = load_inputs(train_photos, config, jpeg=not args.no_jpeg)
    val_x, val_y = load_inputs(val_photos, config, jpeg=False)
    val_x = val_x[:, 0]
    print(f"{len(train_photos)} train / {len(val_photos)} val photos loaded in {time.time() - t0:.1f}s; "
          f"mean {mean} std {std}; {config.size}x{config.size}, width {config.width}, units {list(config.units)}", flush=True)
    model, log = train(args, config, train_x, train_y, val_x, val_y, args.out)
    result = {"args": {k: str(v) for k, v in vars(args).items()}, "epochs": log,
              "parameters": sum(p.numel() for p in model.parameters())}
    result["val"] = scores(predict(model, val_x), val_y)
    if args.out is not None:  # what the engine will run: the f16 file, reloaded
        model = load_weights(args.out).eval()
        result["val_f16"] = scores(predict(model, val_x), val_y)
    print(f"best val: {json.dumps(result.get('val_f16', result['val']))}")
    if args.test:
        result["test"] = score_test(args, model, config, root)
    write_log(args, result)
    return 0


def score_test(args: argparse.Namespace, model: nn.Module, config: AtteNetConfig, root: Path) -> dict:
    """The test split, read once: scores, and with ``--predictions`` every photo's class and probabilities."""
    test_photos = list_split(root, "test")
    test_x, test_y = load_inputs(test_photos, config, jpeg=False)
    probs = predict(model, test_x[:, 0])
    result = scores(probs, test_y)
    print(f"test: {json.dumps(result)}")
    if args.predictions is not None:
        args.predictions.parent.mkdir(parents=True, exist_ok=True)
        args.predictions.write_text(json.dumps(photo_predictions(test_photos, probs, root), indent=0) + "\n")
    return result


def evaluate_file(args: argparse.Namespace, root: Path) -> int:
    """``--evaluate W``: the file's own config and preprocessing, val and (``--test``) test."""
    model = load_weights(args.evaluate).eval()
    config = model.config
    if tuple(config.classes) != CLASSES:
        raise SystemExit(f"{args.evaluate}: classes {list(config.classes)}, expected {list(CLASSES)}")
    val_x, val_y = load_inputs(list_split(root, "val"), config, jpeg=False)
    result = {"weights": str(args.evaluate), "val": scores(predict(model, val_x[:, 0]), val_y)}
    print(f"val: {json.dumps(result['val'])}")
    if args.test:
        result["test"] = score_test(args, model, config, root)
    write_log(args, result)
    return 0


def write_log(args: argparse.Namespace, result: dict) -> None:
    if args.log is not None:
        args.log.parent.mkdir(parents=True, exist_ok=True)
        args.log.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    sys.exit(main())
