"""Network configurations (IA-TCNN, AtteNet, ARCP): the JSON objects of SPEC section 4, validated.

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
# What the residual mean offset is added to (engine extension, see README "Residual base"):
# the last observed position at every step (SPEC), or that position moved on at the
# slot's last observed velocity (constant-velocity extrapolation).
RESIDUAL_BASES = ("last_position", "constant_velocity")
# What one sequence of the network is (SPEC "Agent frame"): the whole window
# (scene) or one agent in its own frame with its nearest neighbours (agent).
FRAMES = ("scene", "agent")

# The engine's bound on every size field (n_max, kernel, units, ...), so every derived shape fits.
MAX_SIZE = 65536
# The largest finite float32: the engine reads every number field as f32.
F32_MAX = 3.4028234663852886e38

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
    residual_base: str = "last_position"
    origin: str = "robot"
    input_scale: float = 1.0
    trained_on: str = ""
    frame: str = "scene"
    neighbours: int = 7
    heading_min_step: float = 0.01
    # Extension: metres per predicted step; step k's position covariance gets
    # (sigma_floor * (k + 1))^2 I added on output (see ia_tcnn.apply_sigma_floor).
    sigma_floor: float = 0.0
    # Extension: seconds between observed frames; None = not stated (the engine then
    # checks no spacing). Not used by the network, only by the engine's fail-safe.
    frame_interval: float | None = None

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
    def slots(self) -> int:
        """Agent slots of one sequence: N_max (scene) or the ego and its K neighbours (agent)."""
        return self.neighbours + 1 if self.frame == "agent" else self.n_max

    @property
    def in_channels(self) -> int:
        """C0: channels of the built input tensor."""
        return self.slots * (self.features + int(self.mask_channel))

    @property
    def head_outputs(self) -> int:
        """Rows of ``head.weight``: P per slot of the window (scene) or P (agent)."""
        return self.head_params if self.frame == "agent" else self.n_max * self.head_params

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
        """Every SPEC field explicitly, defaults included, in SPEC order.

        The extensions (``residual_base``, ``frame``, ``neighbours``,
        ``heading_min_step``, ``sigma_floor``, ``frame_interval``) are written only when they differ from their
        defaults, so a default model's file stays byte-identical and readable
        by any reader of the paper's fields.
        """
        out = {
            "format_version": FORMAT_VERSION,
            "network": NETWORK,
            **{name: getattr(self, name) for name in _SPEC_ORDER if name not in _EXTENSIONS},
        }
        for name, default in _EXTENSIONS.items():
            if getattr(self, name) != default:
                out[name] = getattr(self, name)
        return out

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
        for name in ("input_scale", "heading_min_step", "sigma_floor", "frame_interval"):
            number = values.get(name)
            if isinstance(number, int) and not isinstance(number, bool):
                values[name] = float(number)  # some encoders write 1.0 as 1
        # A missing required field stands in as a valid value, so every other problem is listed too.
        stand_ins = {name: _REQUIRED_STAND_INS[name] for name in missing}
        problems += _field_problems({**_DEFAULTS, **stand_ins, **values})
        if problems:
            raise ConfigError("invalid ia_tcnn config: " + "; ".join(problems))
        return cls(**values)

    @classmethod
    def from_json(cls, text: str) -> IATCNNConfig:
        return cls.from_dict(json.loads(text))


# Key order of SPEC section 4 (after format_version and network).
_SPEC_ORDER = (
    "variant", "profile", "n_max", "t_obs", "t_pred", "kernel", "filters",
    "convs_per_block", "mask_channel", "residual", "residual_base", "origin", "input_scale", "trained_on",
    "frame", "neighbours", "heading_min_step", "sigma_floor", "frame_interval",
)
# Extension fields and their defaults: written to a file only when not the default.
_EXTENSIONS = {"residual_base": "last_position", "frame": "scene", "neighbours": 7, "heading_min_step": 0.01,
               "sigma_floor": 0.0, "frame_interval": None}
_REQUIRED = ("profile", "n_max", "t_obs", "t_pred")
_REQUIRED_STAND_INS = {"profile": "xy", "n_max": 1, "t_obs": 1, "t_pred": 1}
_DEFAULTS = {f.name: f.default for f in fields(IATCNNConfig) if f.name not in _REQUIRED}
assert set(_SPEC_ORDER) == {f.name for f in fields(IATCNNConfig)}


def _is_f32(value: Any) -> bool:
    """A float the engine reads as a finite f32."""
    return isinstance(value, float) and math.isfinite(value) and abs(value) <= F32_MAX


def _field_problems(config: dict[str, Any]) -> list[str]:
    """Type and range checks of every field; JSON gives no types, so check them here."""
    problems = []

    def is_int(value: Any) -> bool:
        return isinstance(value, int) and not isinstance(value, bool)

    for name in ("n_max", "t_obs", "t_pred", "kernel", "filters", "convs_per_block"):
        value = config[name]
        if not is_int(value) or value < 1:
            problems.append(f"{name} must be an integer >= 1, got {value!r}")
        elif value > MAX_SIZE:
            problems.append(f"{name} {value} is over the limit of {MAX_SIZE}")
    for name in ("mask_channel", "residual"):
        if not isinstance(config[name], bool):
            problems.append(f"{name} must be a boolean, got {config[name]!r}")
    choices = {"profile": tuple(PROFILE_FEATURES), "variant": VARIANTS, "origin": ORIGINS,
               "residual_base": RESIDUAL_BASES, "frame": FRAMES}
    for name, allowed in choices.items():
        if config[name] not in allowed:
            problems.append(f"{name} must be one of {list(allowed)}, got {config[name]!r}")
    scale = config["input_scale"]
    if not _is_f32(scale) or scale <= 0:
        problems.append(f"input_scale must be a finite number > 0, got {scale!r}")
    if not is_int(config["neighbours"]) or config["neighbours"] < 0:
        problems.append(f"neighbours must be an integer >= 0, got {config['neighbours']!r}")
    elif config["neighbours"] > MAX_SIZE:
        problems.append(f"neighbours {config['neighbours']} is over the limit of {MAX_SIZE}")
    step = config["heading_min_step"]
    if not _is_f32(step) or step < 0:
        problems.append(f"heading_min_step must be a finite number >= 0, got {step!r}")
    floor = config["sigma_floor"]
    if not _is_f32(floor) or floor < 0:
        problems.append(f"sigma_floor must be a finite number >= 0 (metres per step), got {floor!r}")
    interval = config["frame_interval"]
    if interval is not None and (not _is_f32(interval) or interval <= 0):
        problems.append(f"frame_interval must be a finite number > 0 (seconds), got {interval!r}")
    if not isinstance(config["trained_on"], str):
        problems.append(f"trained_on must be a string, got {config['trained_on']!r}")
    if config["variant"] == "ia_linconv" and config["convs_per_block"] != 1:
        problems.append(f"ia_linconv requires convs_per_block 1, got {config['convs_per_block']!r}")
    return problems


# --------------------------------------------------------------------------
# AtteNet (SPEC sections 2 and 4)

ATTENET = "attenet"
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
DEFAULT_CLASSES = ("off", "red", "green", "yellow")
MAX_CLASSES = 16
STAGE_STRIDES = (1, 2, 2, 2)
# How an image becomes size x size (SPEC section 2, extension "fit"): resize the
# shorter side and centre crop (the SPEC's default), or pad the shorter side to a
# square with the colour ``mean`` and resize (for tight crops of one light).
FITS = ("crop", "pad")


def round_half_up(x: float) -> int:
    """The SPEC's ``round`` of a width: half away from zero (Rust's ``f64::round``), not Python's half-to-even."""
    return math.floor(x + 0.5)


@dataclass(frozen=True)
class AtteNetConfig:
    """Shape and preprocessing of one AtteNet; field names are the JSON keys.

    ``units``, ``mean``, ``std`` and ``classes`` are tuples here and JSON lists in the file.
    """

    width: float = 1.0
    units: tuple[int, ...] = (3, 4, 6, 3)
    se_reduction: int = 16
    resize: int = 256
    size: int = 224
    mean: tuple[float, ...] = IMAGENET_MEAN
    std: tuple[float, ...] = IMAGENET_STD
    bn_eps: float = 1e-5
    fit: str = "crop"
    classes: tuple[str, ...] = DEFAULT_CLASSES
    trained_on: str = ""

    def __post_init__(self) -> None:
        for name in ("units", "mean", "std", "classes"):  # accept lists from Python callers
            value = getattr(self, name)
            if isinstance(value, list):
                object.__setattr__(self, name, tuple(value))
        problems = _attenet_problems({name: getattr(self, name) for name in _ATTENET_ORDER})
        if problems:
            raise ConfigError("invalid attenet config: " + "; ".join(problems))

    @property
    def stem_channels(self) -> int:
        return round_half_up(64 * self.width)

    def planes(self, stage: int) -> int:
        """p of stage s: round(64 * 2^s * width); the stage's units output 4p channels."""
        return round_half_up(64 * 2**stage * self.width)

    def se_hidden(self, stage: int) -> int:
        """h of stage s's SE blocks: max(1, 4p // se_reduction)."""
        return max(1, 4 * self.planes(stage) // self.se_reduction)

    @property
    def out_channels(self) -> int:
        """Channels of F5 (and the fc input): 4p of the last stage."""
        return 4 * self.planes(3)

    @property
    def num_classes(self) -> int:
        return len(self.classes)

    def unit_specs(self) -> list[tuple[int, int, int, int, int]]:
        """(stage, unit, c_in, planes, stride) of every bottleneck unit in network order."""
        specs, c_in = [], self.stem_channels
        for s, count in enumerate(self.units):
            p = self.planes(s)
            for u in range(count):
                specs.append((s, u, c_in, p, STAGE_STRIDES[s] if u == 0 else 1))
                c_in = 4 * p
        return specs

    def feature_size(self) -> int:
        """Spatial side of F5 for a size x size input (conv/pool output-size rule floor((n + 2pad - k) / st) + 1)."""
        n = (self.size + 6 - 7) // 2 + 1  # stem conv 7x7 stride 2 pad 3
        n = (n + 2 - 3) // 2 + 1  # max-pool 3x3 stride 2 pad 1
        for stride in STAGE_STRIDES:
            n = (n + 2 - 3) // stride + 1  # 3x3 pad 1
        return n

    def to_dict(self) -> dict[str, Any]:
        """Every field explicitly, defaults included, in SPEC order; the extension
        ``fit`` only when it is not the default, so a crop model's file stays
        byte-identical."""
        values = {name: getattr(self, name) for name in _ATTENET_ORDER}
        for name in ("units", "mean", "std", "classes"):
            values[name] = list(values[name])
        for name, default in _ATTENET_EXTENSIONS.items():
            if values[name] == default:
                del values[name]
        return {"format_version": FORMAT_VERSION, "network": ATTENET, **values}

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: Any) -> AtteNetConfig:
        if not isinstance(data, dict):
            raise ConfigError("attenet config must be a JSON object")
        problems = []
        unknown = sorted(set(data) - {"format_version", "network", *_ATTENET_ORDER})
        if unknown:
            problems.append(f"unknown fields {unknown}")
        version = data.get("format_version")
        if isinstance(version, bool) or version != FORMAT_VERSION:
            problems.append(f"format_version must be {FORMAT_VERSION}, got {version!r}")
        if data.get("network") != ATTENET:
            problems.append(f"network must be {ATTENET!r}, got {data.get('network')!r}")
        values = {name: data[name] for name in _ATTENET_ORDER if name in data}
        for name in ("width", "bn_eps"):  # some encoders write 1.0 as 1
            if _is_int(values.get(name)):
                values[name] = float(values[name])
        for name in ("mean", "std"):
            if isinstance(values.get(name), list):
                values[name] = [float(v) if _is_int(v) else v for v in values[name]]
        for name in ("units", "mean", "std", "classes"):
            if isinstance(values.get(name), list):
                values[name] = tuple(values[name])
        problems += _attenet_problems({**_ATTENET_DEFAULTS, **values})
        if problems:
            raise ConfigError("invalid attenet config: " + "; ".join(problems))
        return cls(**values)

    @classmethod
    def from_json(cls, text: str) -> AtteNetConfig:
        return cls.from_dict(json.loads(text))


_ATTENET_ORDER = (
    "width", "units", "se_reduction", "resize", "size", "mean", "std", "bn_eps", "fit", "classes", "trained_on",
)
# Extension fields and their defaults: written to a file only when not the default.
_ATTENET_EXTENSIONS = {"fit": "crop"}
_ATTENET_DEFAULTS = {f.name: f.default for f in fields(AtteNetConfig)}
assert set(_ATTENET_ORDER) == set(_ATTENET_DEFAULTS)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _attenet_problems(config: dict[str, Any]) -> list[str]:
    """Type and range checks of every AtteNet field."""
    problems = []
    width = config["width"]
    if not _is_f32(width) or width <= 0:
        problems.append(f"width must be a finite number > 0, got {width!r}")
    elif round_half_up(64 * width) < 1:
        problems.append(f"width {width!r} gives a stem of 0 channels (round(64 * width) must be >= 1)")
    elif 64 * 8 * 4 * width > MAX_SIZE:
        problems.append(f"width {width!r} is over the limit (the last stage's 2048 * width channels must be <= {MAX_SIZE})")
    units = config["units"]
    if not isinstance(units, tuple) or len(units) != 4 or not all(_is_int(u) and 1 <= u <= MAX_SIZE for u in units):
        problems.append(f"units must be a list of 4 integers in 1..={MAX_SIZE}, got {_show(units)}")
    for name in ("se_reduction", "resize", "size"):
        if not _is_int(config[name]) or not 1 <= config[name] <= MAX_SIZE:
            problems.append(f"{name} must be an integer in 1..={MAX_SIZE}, got {config[name]!r}")
    if config["fit"] not in FITS:
        problems.append(f"fit must be one of {list(FITS)}, got {config['fit']!r}")
    crop = config["fit"] == "crop"  # with "pad", resize is unused
    if crop and _is_int(config["resize"]) and _is_int(config["size"]) and config["resize"] < config["size"]:
        problems.append(f"resize ({config['resize']}) must be >= size ({config['size']})")
    for name, positive in (("mean", False), ("std", True)):
        value = config[name]
        ok = isinstance(value, tuple) and len(value) == 3 and all(_is_f32(v) for v in value)
        if not ok or (positive and min(value) <= 0):
            kind = "finite numbers > 0" if positive else "finite numbers"
            problems.append(f"{name} must be a list of 3 {kind} (r, g, b), got {_show(value)}")
    eps = config["bn_eps"]
    if not _is_f32(eps) or eps <= 0:
        problems.append(f"bn_eps must be a finite number > 0, got {eps!r}")
    classes = config["classes"]
    if (
        not isinstance(classes, tuple)
        or not 2 <= len(classes) <= MAX_CLASSES
        or not all(isinstance(c, str) and c for c in classes)
        or len(set(classes)) != len(classes)
    ):
        problems.append(f"classes must be a list of 2..={MAX_CLASSES} distinct non-empty strings, got {_show(classes)}")
    if not isinstance(config["trained_on"], str):
        problems.append(f"trained_on must be a string, got {config['trained_on']!r}")
    return problems


def _show(value: Any) -> str:
    return repr(list(value)) if isinstance(value, tuple) else repr(value)


# --------------------------------------------------------------------------
# ARCP (SPEC sections 3 and 4)

ARCP = "arcp"
IMAGE = "image"
MOTION = "motion"
MODALITIES = (IMAGE, MOTION)
FUSION_POOLS = ("avg", "flatten")
FC1_UNITS = 512  # fusion.fc1 outputs (SPEC section 3)
DECISIONS = ("cross", "dont_cross")  # softmax index 0 = Cross, 1 = Don't cross
# Values of G per slot and predicted step: pose (mu_x, mu_y, mu_v, sigma_x, sigma_y, sigma_v, rho), xy (mu_x, mu_y, sigma_x, sigma_y, rho).
G_VALUES = {"xy": 5, "pose": 7}
# The sub-config of each modality, by its JSON key.
_SUB_CONFIGS = {MOTION: ("tcnn", IATCNNConfig), IMAGE: ("attenet", AtteNetConfig)}


@dataclass(frozen=True)
class ARCPConfig:
    """The fused crossing decision; field names are the JSON keys.

    ``tcnn`` (an IA-TCNN config) is present exactly when "motion" is a
    modality, ``attenet`` exactly when "image" is. ``motion_h`` and
    ``motion_w`` are the grid of m only without "image" (with it, the grid is
    F5's); they are validated and written either way. The order of
    ``modalities`` has no effect (F5's channels always come first in f).
    """

    tcnn: IATCNNConfig | None = None
    attenet: AtteNetConfig | None = None
    modalities: tuple[str, ...] = MODALITIES
    motion_channels: int = 32
    motion_h: int = 7
    motion_w: int = 7
    fusion_pool: str = "avg"
    threshold: float = 0.5
    trained_on: str = ""

    def __post_init__(self) -> None:
        if isinstance(self.modalities, list):  # accept lists from Python callers
            object.__setattr__(self, "modalities", tuple(self.modalities))
        if _is_int(self.threshold):
            object.__setattr__(self, "threshold", float(self.threshold))
        problems = _arcp_problems({name: getattr(self, name) for name in _ARCP_ORDER})
        for key, cls in _SUB_CONFIGS.values():
            value = getattr(self, key)
            if value is not None and not isinstance(value, cls):
                problems.append(f"{key} must be an {cls.__name__}, got {type(value).__name__}")
        problems += _presence_problems(self.modalities, {key for key, _ in _SUB_CONFIGS.values() if getattr(self, key) is not None})
        if problems:
            raise ConfigError("invalid arcp config: " + "; ".join(problems))

    @property
    def uses_image(self) -> bool:
        return IMAGE in self.modalities

    @property
    def uses_motion(self) -> bool:
        return MOTION in self.modalities

    @property
    def grid(self) -> tuple[int, int]:
        """(H, W) of m and f: F5's spatial size with "image", else (motion_h, motion_w)."""
        if self.uses_image:
            side = self.attenet.feature_size()
            return side, side
        return self.motion_h, self.motion_w

    @property
    def g_values(self) -> int:
        """Values of G per slot and step: 7 (pose) or 5 (xy)."""
        return G_VALUES[self.tcnn.profile]

    @property
    def g_len(self) -> int:
        """len(G) = N_max * T_pred * (7|5): the fusion.motion inputs."""
        return self.tcnn.n_max * self.tcnn.t_pred * self.g_values

    @property
    def motion_outputs(self) -> int:
        """D = H * W * C_m: the fusion.motion outputs, (h, w, c) order."""
        h, w = self.grid
        return h * w * self.motion_channels

    @property
    def f5_channels(self) -> int:
        return self.attenet.out_channels if self.uses_image else 0

    @property
    def fusion_channels(self) -> int:
        """C of f: F5's channels (with "image") then C_m (with "motion")."""
        return self.f5_channels + (self.motion_channels if self.uses_motion else 0)

    @property
    def fc1_in(self) -> int:
        """fusion.fc1 inputs: C ("avg") or H * W * C ("flatten")."""
        h, w = self.grid
        return self.fusion_channels * (1 if self.fusion_pool == "avg" else h * w)

    def to_dict(self) -> dict[str, Any]:
        """Every field explicitly, defaults included, in SPEC order; an unused sub-config is absent."""
        data: dict[str, Any] = {"format_version": FORMAT_VERSION, "network": ARCP}
        for key in ("tcnn", "attenet"):
            if getattr(self, key) is not None:
                data[key] = getattr(self, key).to_dict()
        values = {name: getattr(self, name) for name in _ARCP_ORDER}
        values["modalities"] = list(values["modalities"])
        return {**data, **values}

    def to_json(self) -> str:
        return json.dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: Any) -> ARCPConfig:
        if not isinstance(data, dict):
            raise ConfigError("arcp config must be a JSON object")
        problems = []
        keys = {"format_version", "network", "tcnn", "attenet", *_ARCP_ORDER}
        unknown = sorted(set(data) - keys)
        if unknown:
            problems.append(f"unknown fields {unknown}")
        version = data.get("format_version")
        if isinstance(version, bool) or version != FORMAT_VERSION:
            problems.append(f"format_version must be {FORMAT_VERSION}, got {version!r}")
        if data.get("network") != ARCP:
            problems.append(f"network must be {ARCP!r}, got {data.get('network')!r}")
        values: dict[str, Any] = {name: data[name] for name in _ARCP_ORDER if name in data}
        if isinstance(values.get("modalities"), list):
            values["modalities"] = tuple(values["modalities"])
        if _is_int(values.get("threshold")):
            values["threshold"] = float(values["threshold"])  # some encoders write 1.0 as 1
        problems += _arcp_problems({**_ARCP_DEFAULTS, **values})
        modalities = values.get("modalities", _ARCP_DEFAULTS["modalities"])
        problems += _presence_problems(modalities, {key for key, _ in _SUB_CONFIGS.values() if key in data})
        for key, sub_cls in _SUB_CONFIGS.values():
            if key in data:
                try:
                    values[key] = sub_cls.from_dict(data[key])
                except ConfigError as error:
                    problems.append(f"{key}: {error}")
        if problems:
            raise ConfigError("invalid arcp config: " + "; ".join(problems))
        return cls(**values)

    @classmethod
    def from_json(cls, text: str) -> ARCPConfig:
        return cls.from_dict(json.loads(text))


_ARCP_ORDER = ("modalities", "motion_channels", "motion_h", "motion_w", "fusion_pool", "threshold", "trained_on")
_ARCP_DEFAULTS = {f.name: f.default for f in fields(ARCPConfig) if f.name in _ARCP_ORDER}
assert set(_ARCP_ORDER) | {"tcnn", "attenet"} == {f.name for f in fields(ARCPConfig)}


def _valid_modalities(modalities: Any) -> bool:
    return (
        isinstance(modalities, tuple)
        and len(modalities) >= 1
        and all(isinstance(m, str) and m in MODALITIES for m in modalities)
        and len(set(modalities)) == len(modalities)
    )


def _arcp_problems(config: dict[str, Any]) -> list[str]:
    """Type and range checks of ARCP's own fields (not the sub-configs)."""
    problems = []
    if not _valid_modalities(config["modalities"]):
        problems.append(
            f"modalities must be a non-empty list of distinct values from {list(MODALITIES)}, "
            f"got {_show(config['modalities'])}"
        )
    for name in ("motion_channels", "motion_h", "motion_w"):
        if not _is_int(config[name]) or not 1 <= config[name] <= MAX_SIZE:
            problems.append(f"{name} must be an integer in 1..={MAX_SIZE}, got {config[name]!r}")
    if config["fusion_pool"] not in FUSION_POOLS:
        problems.append(f"fusion_pool must be one of {list(FUSION_POOLS)}, got {config['fusion_pool']!r}")
    threshold = config["threshold"]
    if not _is_f32(threshold) or not 0.0 <= threshold <= 1.0:
        problems.append(f"threshold must be a number in [0, 1], got {threshold!r}")
    if not isinstance(config["trained_on"], str):
        problems.append(f"trained_on must be a string, got {config['trained_on']!r}")
    return problems


def _presence_problems(modalities: Any, present: set[str]) -> list[str]:
    """A sub-config must be present exactly when its modality is used (unchecked if modalities are invalid)."""
    if not _valid_modalities(modalities):
        return []
    problems = []
    for modality, (key, _) in _SUB_CONFIGS.items():
        if modality in modalities and key not in present:
            problems.append(f"missing field {key!r} (modality {modality!r} uses it)")
        elif modality not in modalities and key in present:
            problems.append(f"unexpected field {key!r}: modality {modality!r} is not used")
    return problems


NetworkConfig = IATCNNConfig | AtteNetConfig | ARCPConfig
_CONFIG_CLASSES = {NETWORK: IATCNNConfig, ATTENET: AtteNetConfig, ARCP: ARCPConfig}


def config_from_dict(data: Any) -> Any:
    """The config of any network the reference reads (also ``ncp``, and ``forest`` as a checked dict), chosen by
    its ``network`` field."""
    from .forest import FOREST, check_forest_config  # both build on this module
    from .ncp import NCP, NCPConfig

    if isinstance(data, dict) and data.get("network") == FOREST:
        return check_forest_config(data)  # the reference keeps a forest's config as a dict
    classes: dict[str, Any] = {**_CONFIG_CLASSES, NCP: NCPConfig}
    if not isinstance(data, dict):
        raise ConfigError("config must be a JSON object")
    network = data.get("network")
    if not isinstance(network, str) or network not in classes:
        problems = [f"network must be one of {sorted([*classes, FOREST])}, got {network!r}"]
        version = data.get("format_version")
        if isinstance(version, bool) or version != FORMAT_VERSION:
            problems.append(f"format_version must be {FORMAT_VERSION}, got {version!r}")
        raise ConfigError("invalid config: " + "; ".join(problems))
    return classes[network].from_dict(data)


def config_from_json(text: str) -> NetworkConfig:
    return config_from_dict(json.loads(text))
