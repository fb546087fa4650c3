"""PyTorch reference of NCP(TLR+MP), the crossing classifier on both streams' predictions
(docs/contract.md, "NCP and the Random Forest").

Module tree (= weight-file names): ``tcnn`` (IA-TCNN), ``attenet`` (AtteNet),
``ncp.fc1`` ``[hidden, L + 1 + len(G)]``, ``ncp.fc2`` ``[2, hidden]``. Forward:

- ``x = concat(light_probs [L], has_image [1], G)``: AtteNet's softmax and 1 when an
  image is given, zeros and 0 when not; ``G`` exactly ARCP's fusion input (the same code).
- ``h = elu(fc1 x)``, ``p = softmax(fc2 h)``, index 0 = Cross.

The sub-networks can be frozen (``freeze_streams``) so that only the classifier trains.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor, nn

from .arcp import ARCP, TCNN_OUTPUTS
from .attenet import NUM_BATCHES_TRACKED, AtteNet, elu, randomise_
from .config import FORMAT_VERSION, G_VALUES, AtteNetConfig, ConfigError, IATCNNConfig
from .files import DTYPES, read_safetensors, write_safetensors
from .ia_tcnn import IATCNN

NCP = "ncp"
_ORDER = ("hidden", "threshold", "trained_on")


@dataclass(frozen=True)
class NCPConfig:
    tcnn: IATCNNConfig
    attenet: AtteNetConfig
    hidden: int = 256
    threshold: float = 0.5
    trained_on: str = ""

    def __post_init__(self) -> None:
        problems = _own_field_problems({name: getattr(self, name) for name in _ORDER})
        if problems:
            raise ConfigError("invalid ncp config: " + "; ".join(problems))

    @property
    def light_classes(self) -> int:
        return len(self.attenet.classes)

    @property
    def g_len(self) -> int:
        return self.tcnn.n_max * self.tcnn.t_pred * G_VALUES[self.tcnn.profile]

    @property
    def input_len(self) -> int:
        """L + 1 + len(G)."""
        return self.light_classes + 1 + self.g_len

    def to_dict(self) -> dict[str, Any]:
        return {
            "format_version": FORMAT_VERSION, "network": NCP, "tcnn": self.tcnn.to_dict(),
            "attenet": self.attenet.to_dict(), **{name: getattr(self, name) for name in _ORDER},
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: Any) -> NCPConfig:
        if not isinstance(data, dict):
            raise ConfigError("ncp config must be a JSON object")
        problems = []
        unknown = sorted(set(data) - {"format_version", "network", "tcnn", "attenet", *_ORDER})
        if unknown:
            problems.append(f"unknown fields {unknown}")
        version = data.get("format_version")
        if isinstance(version, bool) or version != FORMAT_VERSION:
            problems.append(f"format_version must be {FORMAT_VERSION}, got {version!r}")
        if data.get("network") != NCP:
            problems.append(f"network must be {NCP!r}, got {data.get('network')!r}")
        subs: dict[str, Any] = {}
        for key, sub_cls in (("tcnn", IATCNNConfig), ("attenet", AtteNetConfig)):
            if key not in data:
                problems.append(f"missing {key}")
                continue
            try:
                subs[key] = sub_cls.from_dict(data[key])
            except ConfigError as error:
                problems.append(f"{key}: {error}")
        values = {name: data[name] for name in _ORDER if name in data}
        if isinstance(values.get("threshold"), int) and not isinstance(values["threshold"], bool):
            values["threshold"] = float(values["threshold"])
        # The own fields are checked with the sub-configs, so every problem is listed at once.
        problems += _own_field_problems({**_DEFAULTS, **values})
        if problems:
            raise ConfigError("invalid ncp config: " + "; ".join(problems))
        return cls(**subs, **values)

    @classmethod
    def from_json(cls, text: str) -> NCPConfig:
        return cls.from_dict(json.loads(text))


_DEFAULTS = {"hidden": 256, "threshold": 0.5, "trained_on": ""}


def _own_field_problems(values: dict[str, Any]) -> list[str]:
    """Type and range checks of NCP's own fields (not the sub-configs)."""
    problems = []
    hidden, threshold = values["hidden"], values["threshold"]
    if isinstance(hidden, bool) or not isinstance(hidden, int) or not 1 <= hidden <= 65536:
        problems.append(f"hidden must be an integer in 1..65536, got {hidden!r}")
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not 0.0 <= threshold <= 1.0:
        problems.append(f"threshold must be in [0, 1], got {threshold!r}")
    if not isinstance(values["trained_on"], str):
        problems.append("trained_on must be a string")
    return problems


class Classifier(nn.Module):
    def __init__(self, config: NCPConfig):
        super().__init__()
        self.fc1 = nn.Linear(config.input_len, config.hidden)
        self.fc2 = nn.Linear(config.hidden, 2)


class NCPModel(nn.Module):
    """NCP of ``config``: ``tcnn``, ``attenet``, ``ncp`` (the classifier)."""

    def __init__(self, config: NCPConfig):
        super().__init__()
        self.config = config
        self.tcnn = IATCNN(config.tcnn)
        self.attenet = AtteNet(config.attenet)
        self.ncp = Classifier(config)

    def freeze_streams(self, frozen: bool = True) -> NCPModel:
        """Stop (or restart) gradients into both sub-networks: the paper's NCP trains on the
        predictions of already trained modules."""
        for module in (self.tcnn, self.attenet):
            for p in module.parameters():
                p.requires_grad_(not frozen)
        return self

    def forward(self, window: Tensor, mask: Tensor, image: Tensor | None = None,
                trace: bool = False) -> dict[str, Tensor]:
        """``window [B,N,T_obs,F]``, ``mask [B,N,T_obs]``, ``image [B,size,size,3]`` or None.

        Returns ``p_cross [B]``, ``logits``, ``probs``, the IA-TCNN outputs under ``tcnn.``,
        ``attenet.probs`` with an image; with ``trace`` also ``trace.x`` and ``trace.fc1``.
        """
        batch = window.shape[0]
        t = self.tcnn(window, mask, trace=True)
        # G is ARCP's fusion input: the same functions, on this module's tcnn.
        if self.tcnn.config.frame == "agent":
            g = ARCP.agent_gaussian_params(self, t)
        else:
            g = ARCP.gaussian_params(self, window, mask, t["trace.head"], t["trace.origin"])
        out = {f"tcnn.{name}": t[name] for name in TCNN_OUTPUTS if name in t}
        if image is None:
            light = torch.zeros(batch, self.config.light_classes + 1, dtype=g.dtype)
        else:
            if image.shape[0] != batch:
                raise ValueError(f"image has batch {image.shape[0]}, window {batch}")
            probs = self.attenet(image)["probs"]
            out["attenet.probs"] = probs
            light = torch.cat([probs, torch.ones(batch, 1, dtype=probs.dtype)], dim=-1)
        x = torch.cat([light, g], dim=-1)
        fc1 = elu(self.ncp.fc1(x))
        logits = self.ncp.fc2(fc1)
        probs = torch.softmax(logits, dim=-1)
        result = {"p_cross": probs[:, 0], "logits": logits, "probs": probs, **out}
        if trace:
            result["trace.x"] = x
            result["trace.fc1"] = fc1
        return result

    def weights(self) -> dict[str, Tensor]:
        """The state_dict without AtteNet's ``num_batches_tracked``: the tensors a weight file holds."""
        return {k: v for k, v in self.state_dict().items() if not k.endswith(NUM_BATCHES_TRACKED)}

    def load_weights(self, tensors: dict[str, Tensor]) -> None:
        own = self.state_dict()
        state = {k: v for k, v in tensors.items() if not k.endswith(NUM_BATCHES_TRACKED)}
        state.update({k: v for k, v in own.items() if k.endswith(NUM_BATCHES_TRACKED)})
        self.load_state_dict(state, strict=True)


# std = gain / sqrt(fan_in): p_cross well away from 0.5 without saturating (as ARCP's goldens).
CLASSIFIER_GAIN = {"fc1": 2.0, "fc2": 2.0}


def random_ncp(config: NCPConfig, seed: int) -> NCPModel:
    """A seeded random NCP, in eval mode: ``tcnn`` torch's default init after
    ``torch.manual_seed(seed)``, ``attenet`` ``randomise_(seed + 1)``, the classifier
    N(0, (gain / sqrt(fan_in))^2) weights and U(-0.2, 0.2) biases from ``seed + 2``."""
    torch.manual_seed(seed)
    model = NCPModel(config)
    randomise_(model.attenet, seed + 1)
    gen = torch.Generator().manual_seed(seed + 2)
    with torch.no_grad():
        for name, gain in CLASSIFIER_GAIN.items():
            layer = getattr(model.ncp, name)
            fan_in = layer.weight.shape[1]
            layer.weight.copy_(torch.randn(layer.weight.shape, generator=gen, dtype=torch.float64)
                               * (gain / fan_in**0.5))
            layer.bias.copy_(torch.rand(layer.bias.shape, generator=gen, dtype=torch.float64) * 0.4 - 0.2)
    return model.eval()


def ncp_reference_outputs(config: NCPConfig, weights: dict[str, Tensor], window: Tensor, mask: Tensor,
                          image: Tensor | None) -> dict[str, Tensor]:
    """Outputs and trace in float64 from the stored weights (inference mode), as float32."""
    model = NCPModel(config).double().eval()
    model.load_weights({name: t.double() for name, t in weights.items()})
    with torch.no_grad():
        out = model(window.double(), mask.double(), None if image is None else image.double(), trace=True)
    return {name: t.float().contiguous() for name, t in out.items()}


def write_ncp(path, model: NCPModel, dtype: str = "f32") -> dict[str, Tensor]:
    """A weight file of ``model`` (rounded to ``dtype``: f32, f16 or bf16), its config in the
    metadata; returns the tensors as stored."""
    weights = {k: t.detach().to(DTYPES[dtype]).contiguous() for k, t in model.weights().items()}
    write_safetensors(path, weights, {"config": model.config.to_json()})
    return weights


def load_ncp(path) -> NCPModel:
    """An NCP from a weight file, in eval mode, parameters in float32."""
    tensors, metadata = read_safetensors(path)
    model = NCPModel(NCPConfig.from_json(metadata["config"]))
    model.load_weights({k: t.float() for k, t in tensors.items()})
    return model.eval()
