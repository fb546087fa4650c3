"""IA-TCNN configuration: the JSON object of SPEC section 4, validated.

The same object travels in every weight file's ``__metadata__["config"]``, so
parsing is strict (unknown fields are an error) exactly like the engine's.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields
from typing import Any

FORMAT_VERSION = 1
NETWORK = "ia_tcnn"
VARIANTS = ("ia_tcnn", "ia_linconv", "ia_drestcnn")
ORIGINS = ("robot", "centroid")

# Features per frame (F) and head outputs per slot and step (P).
PROFILE_FEATURES = {"xy": 2, "pose": 5}
PROFILE_HEAD_PARAMS = {"xy": 6, "pose": 10}


class ConfigError(ValueError):
    """A config that the engine would refuse; the message lists every problem."""


@dataclass(frozen=True)
class IATCNNConfig:
    """Shape and behaviour of one IA-TCNN; field names are the JSON keys."""

    profile: str
    n_max: int
    t_obs: int
    t_pred: int
    variant: str = "ia_tcnn"
    kernel: int = 30
    filters: int = 128
    convs_per_block: int = 1
    mask_channel: bool = True
    residual: bool = True
    origin: str = "robot"
    input_scale: float = 1.0
    trained_on: str = ""

    def __post_init__(self) -> None:
        problems = _field_problems({name: getattr(self, name) for name in _SPEC_ORDER})
        if problems:
            raise ConfigError("invalid ia_tcnn config: " + "; ".join(problems))

    @property
    def features(self) -> int:
        """F: features per agent and frame."""
        return PROFILE_FEATURES[self.profile]

    @property
    def head_params(self) -> int:
        """P: head outputs per agent slot and predicted step."""
        return PROFILE_HEAD_PARAMS[self.profile]

    @property
    def in_channels(self) -> int:
        """C0: channels of the built input tensor."""
        return self.n_max * (self.features + int(self.mask_channel))

    @property
    def length(self) -> int:
        """L: time steps the convolutions run over (observed + predicted)."""
        return self.t_obs + self.t_pred

    def dilations(self) -> list[list[int]]:
        """Dilation of every conv, per block, in network order.

        IA-DResTCNN's middle block lists (conv_a, conv_b), which share one
        dilation and advance the counter once.
        """
        n = self.convs_per_block
        if self.variant == "ia_linconv":
            return [[1] * n for _ in range(3)]
        if self.variant == "ia_drestcnn":
            middle = n + 1
            return [
                list(range(1, n + 1)),
                [middle, middle],
                list(range(middle + 1, middle + 1 + n)),
            ]
        return [list(range(1 + b * n, 1 + (b + 1) * n)) for b in range(3)]

    def to_dict(self) -> dict[str, Any]:
        """Every field explicitly, defaults included, in SPEC order."""
        return {
            "format_version": FORMAT_VERSION,
            "network": NETWORK,
            **{name: getattr(self, name) for name in _SPEC_ORDER},
        }

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: Any) -> IATCNNConfig:
        if not isinstance(data, dict):
            raise ConfigError("ia_tcnn config must be a JSON object")
        problems = []
        unknown = sorted(set(data) - {"format_version", "network", *_SPEC_ORDER})
        if unknown:
            problems.append(f"unknown fields {unknown}")
        version = data.get("format_version")
        if isinstance(version, bool) or version != FORMAT_VERSION:
            problems.append(f"format_version must be {FORMAT_VERSION}, got {version!r}")
        if data.get("network") != NETWORK:
            problems.append(f"network must be {NETWORK!r}, got {data.get('network')!r}")
        missing = [name for name in _REQUIRED if name not in data]
        if missing:
            problems.append(f"missing fields {missing}")
        values = {name: data[name] for name in _SPEC_ORDER if name in data}
        scale = values.get("input_scale")
        if isinstance(scale, int) and not isinstance(scale, bool):
            values["input_scale"] = float(scale)  # some encoders write 1.0 as 1
        if not missing:
            problems += _field_problems({**_DEFAULTS, **values})
        if problems:
            raise ConfigError("invalid ia_tcnn config: " + "; ".join(problems))
        return cls(**values)

    @classmethod
    def from_json(cls, text: str) -> IATCNNConfig:
        return cls.from_dict(json.loads(text))


# Key order of SPEC section 4 (after format_version and network).
_SPEC_ORDER = (
    "variant", "profile", "n_max", "t_obs", "t_pred", "kernel", "filters",
    "convs_per_block", "mask_channel", "residual", "origin", "input_scale", "trained_on",
)
_REQUIRED = ("profile", "n_max", "t_obs", "t_pred")
_DEFAULTS = {f.name: f.default for f in fields(IATCNNConfig) if f.name not in _REQUIRED}
assert set(_SPEC_ORDER) == {f.name for f in fields(IATCNNConfig)}


def _field_problems(config: dict[str, Any]) -> list[str]:
    """Type and range checks of every field; JSON gives no types, so check them here."""
    problems = []

    def is_int(value: Any) -> bool:
        return isinstance(value, int) and not isinstance(value, bool)

    for name in ("n_max", "t_obs", "t_pred", "kernel", "filters", "convs_per_block"):
        value = config[name]
        if not is_int(value) or value < 1:
            problems.append(f"{name} must be an integer >= 1, got {value!r}")
    for name in ("mask_channel", "residual"):
        if not isinstance(config[name], bool):
            problems.append(f"{name} must be a boolean, got {config[name]!r}")
    choices = {"profile": tuple(PROFILE_FEATURES), "variant": VARIANTS, "origin": ORIGINS}
    for name, allowed in choices.items():
        if config[name] not in allowed:
            problems.append(f"{name} must be one of {list(allowed)}, got {config[name]!r}")
    scale = config["input_scale"]
    if not isinstance(scale, float) or not math.isfinite(scale) or scale <= 0:
        problems.append(f"input_scale must be a finite number > 0, got {scale!r}")
    if not isinstance(config["trained_on"], str):
        problems.append(f"trained_on must be a string, got {config['trained_on']!r}")
    if config["variant"] == "ia_linconv" and config["convs_per_block"] != 1:
        problems.append(f"ia_linconv requires convs_per_block 1, got {config['convs_per_block']!r}")
    return problems
