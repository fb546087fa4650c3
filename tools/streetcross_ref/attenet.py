"""PyTorch reference of AtteNet, the traffic-light classifier (SPEC section 2).

A pre-activation ResNet-50 with ELU (alpha 1) in place of every ReLU and a
squeeze-excitation block in every bottleneck unit. The modules work in NCHW,
as PyTorch does; the public forward takes and returns NHWC tensors, the
engine's layout. Parameter names are the weight-file tensor names of SPEC
section 4. Batch norm runs in inference mode (running statistics) whenever
the module is in ``eval()`` mode; ``reference`` callers must set it.

``num_batches_tracked`` buffers exist (they are part of ``nn.BatchNorm2d``)
but are not weights: ``weights()`` leaves them out and ``load_weights()``
accepts files with or without them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .config import AtteNetConfig

NUM_BATCHES_TRACKED = "num_batches_tracked"


def elu(x: Tensor) -> Tensor:
    return F.elu(x, alpha=1.0)


class Stem(nn.Module):
    """conv 7x7 stride 2 pad 3 (no bias) -> BN -> ELU -> max-pool 3x3 stride 2 pad 1 (padding is -inf)."""

    def __init__(self, channels: int, eps: float):
        super().__init__()
        self.conv = nn.Conv2d(3, channels, 7, stride=2, padding=3, bias=False)
        self.bn = nn.BatchNorm2d(channels, eps=eps)

    def forward(self, x: Tensor) -> Tensor:
        return F.max_pool2d(elu(self.bn(self.conv(x))), kernel_size=3, stride=2, padding=1)


class SqueezeExcitation(nn.Module):
    """z = sigmoid(fc2(elu(fc1(mean_hw(r))))), fc1/fc2 1x1 convs with bias; returns r * z."""

    def __init__(self, channels: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Conv2d(channels, hidden, 1, bias=True)
        self.fc2 = nn.Conv2d(hidden, channels, 1, bias=True)

    def forward(self, r: Tensor) -> Tensor:
        z = r.mean(dim=(2, 3), keepdim=True)
        z = torch.sigmoid(self.fc2(elu(self.fc1(z))))
        return r * z


class Bottleneck(nn.Module):
    """Pre-activation bottleneck unit with SE: y = shortcut + se(r)."""

    def __init__(self, c_in: int, planes: int, stride: int, se_hidden: int, eps: float):
        super().__init__()
        c_out = 4 * planes
        self.bn1 = nn.BatchNorm2d(c_in, eps=eps)
        self.conv1 = nn.Conv2d(c_in, planes, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes, eps=eps)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes, eps=eps)
        self.conv3 = nn.Conv2d(planes, c_out, 1, bias=False)
        self.se = SqueezeExcitation(c_out, se_hidden)
        # A projection exactly when the shapes differ; it is applied to a = elu(bn1(x)), not to x.
        projection = c_in != c_out or stride != 1
        self.shortcut = nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False) if projection else None

    def forward(self, x: Tensor) -> Tensor:
        a = elu(self.bn1(x))
        shortcut = x if self.shortcut is None else self.shortcut(a)
        r = self.conv1(a)
        r = self.conv2(elu(self.bn2(r)))
        r = self.conv3(elu(self.bn3(r)))
        return shortcut + self.se(r)


class AtteNet(nn.Module):
    """AtteNet of ``config``: ``stem``, ``stages.{s}.{u}``, ``bn_final``, ``fc``."""

    def __init__(self, config: AtteNetConfig, dropout: float = 0.5):
        super().__init__()
        self.config = config
        eps = config.bn_eps
        self.stem = Stem(config.stem_channels, eps)
        stages: list[list[nn.Module]] = [[] for _ in config.units]
        for s, _u, c_in, planes, stride in config.unit_specs():
            stages[s].append(Bottleneck(c_in, planes, stride, config.se_hidden(s), eps))
        self.stages = nn.ModuleList(nn.ModuleList(units) for units in stages)
        self.bn_final = nn.BatchNorm2d(config.out_channels, eps=eps)
        self.dropout = dropout  # training only; not a config field (the engine never trains)
        self.fc = nn.Linear(config.out_channels, config.num_classes)

    def forward(self, image: Tensor, trace: bool = False) -> dict[str, Tensor]:
        """Classify ``image [B, size, size, 3]`` (NHWC, already normalised).

        Returns ``logits [B, C]``, ``probs [B, C]`` and ``features [B, h, w, c]``
        (F5, NHWC); with ``trace`` also ``trace.stem`` (after the max-pool),
        ``trace.stages.{s}.{u}`` (each unit's y), ``trace.f5`` and
        ``trace.pool [B, c]``, every map NHWC.
        """
        out: dict[str, Tensor] = {}
        x = self.stem(image.permute(0, 3, 1, 2))
        if trace:
            out["trace.stem"] = nhwc(x)
        for s, stage in enumerate(self.stages):
            for u, unit in enumerate(stage):
                x = unit(x)
                if trace:
                    out[f"trace.stages.{s}.{u}"] = nhwc(x)
        f5 = elu(self.bn_final(x))
        pool = f5.mean(dim=(2, 3))
        logits = self.fc(F.dropout(pool, self.dropout, training=self.training))
        result = {"logits": logits, "probs": torch.softmax(logits, dim=-1), "features": nhwc(f5)}
        if trace:
            out["trace.f5"] = result["features"]
            out["trace.pool"] = pool
        return {**result, **out}

    def weights(self) -> dict[str, Tensor]:
        """The state_dict without ``num_batches_tracked``: the tensors a weight file holds."""
        return {k: v for k, v in self.state_dict().items() if not k.endswith(NUM_BATCHES_TRACKED)}

    def load_weights(self, tensors: dict[str, Tensor]) -> None:
        """Strict load of weight-file tensors; ``num_batches_tracked`` may be present or not."""
        own = self.state_dict()
        state = {k: v for k, v in tensors.items() if not k.endswith(NUM_BATCHES_TRACKED)}
        state.update({k: v for k, v in own.items() if k.endswith(NUM_BATCHES_TRACKED)})
        self.load_state_dict(state, strict=True)


def nhwc(x: Tensor) -> Tensor:
    return x.permute(0, 2, 3, 1).contiguous()


# Gains of the seeded random init (std = gain / sqrt(fan_in)); chosen so that,
# with the randomised batch norms below, every trace stays O(0.1..10) through
# the depth instead of vanishing or exploding (tools/tests/test_attenet.py checks).
INIT_GAIN = {"conv": 1.2, "conv3": 0.6, "shortcut": 1.0, "se": 1.0, "fc": 1.0}


def randomise_(model: AtteNet, seed: int) -> AtteNet:
    """Seeded random weights for goldens and examples, every BN non-trivial.

    BN: weight ~ U(0.5, 1.5), bias ~ U(-0.2, 0.2), running_mean ~ U(-0.2, 0.2),
    running_var ~ U(0.5, 1.5), so folding BN into the convs is exercised.
    Convs and linears: N(0, (gain / sqrt(fan_in))^2); biases ~ U(-0.2, 0.2).
    Drawn from one ``torch.Generator`` in module order, so the result depends
    on the seed and the config only.
    """
    gen = torch.Generator().manual_seed(seed)

    def uniform(t: Tensor, lo: float, hi: float) -> None:
        t.copy_(torch.rand(t.shape, generator=gen, dtype=torch.float64) * (hi - lo) + lo)

    def normal(t: Tensor, gain: float) -> None:
        fan_in = t[0].numel()
        t.copy_(torch.randn(t.shape, generator=gen, dtype=torch.float64) * (gain / fan_in**0.5))

    with torch.no_grad():
        for name, module in model.named_modules():
            leaf = name.rsplit(".", 1)[-1]
            if isinstance(module, nn.BatchNorm2d):
                uniform(module.weight, 0.5, 1.5)
                uniform(module.bias, -0.2, 0.2)
                uniform(module.running_mean, -0.2, 0.2)
                uniform(module.running_var, 0.5, 1.5)
            elif isinstance(module, (nn.Conv2d, nn.Linear)):
                if leaf in ("fc1", "fc2"):
                    gain = INIT_GAIN["se"]
                elif leaf in ("conv3", "shortcut", "fc"):
                    gain = INIT_GAIN[leaf]
                else:
                    gain = INIT_GAIN["conv"]
                normal(module.weight, gain)
                if module.bias is not None:
                    uniform(module.bias, -0.2, 0.2)
    return model


def random_attenet(config: AtteNetConfig, seed: int) -> AtteNet:
    """A seeded random AtteNet (``randomise_``), in eval mode."""
    return randomise_(AtteNet(config), seed).eval()
