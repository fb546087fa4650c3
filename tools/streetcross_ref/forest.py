"""The Random Forest baseline (Radwan et al., IROS 2017) as the engine reads it
(docs/contract.md, "NCP and the Random Forest").

A fitted scikit-learn ``RandomForestClassifier`` becomes flat node arrays:
``forest.feature`` (i32, -1 at a leaf), ``forest.threshold`` (f32), ``forest.left`` and
``forest.right`` (i32 node indices within the whole array, -1 at a leaf), ``forest.p_cross``
(f32, a leaf's class-0 = Cross fraction) and ``forest.roots`` (i32, one per tree).

Exactness: sklearn compares float32 features with float64 thresholds. Each threshold is
stored as the largest float32 <= the float64 one, so that for every float32 x,
``x <= t32`` exactly when ``x <= t64``: the engine's float32 comparisons take sklearn's
branches. The features themselves come from the engine (``streetcross export-crossing``);
nothing here computes them.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

import math

from .config import F32_MAX, FORMAT_VERSION, MAX_SIZE, ConfigError
from .files import read_safetensors, write_safetensors

FOREST = "forest"
FEATURE_VERSION = 1
TICK_VALUES = 3  # has_image, agents_now, vehicles_in_corridor (after the L light probabilities)
OBJECT_VALUES = 13
DEFAULT_FEATURES = {
    "version": FEATURE_VERSION, "objects": 8, "horizon": 10.0, "margin": 1.5,
    "corridor": {"x_min": 0.0, "x_max": 12.0, "y_min": -1.0, "y_max": 1.0}, "light_classes": 4,
}
CROSS = 0  # the label of "safe to cross", as in every other network (index 0 = Cross)


def feature_config(**overrides: Any) -> dict[str, Any]:
    """The features config with every field explicit."""
    unknown = set(overrides) - set(DEFAULT_FEATURES)
    if unknown:
        raise ValueError(f"unknown feature config fields {sorted(unknown)}")
    return {**DEFAULT_FEATURES, **overrides}


def feature_count(features: dict[str, Any]) -> int:
    """L + 3 + 13 M."""
    return features["light_classes"] + TICK_VALUES + OBJECT_VALUES * features["objects"]


def f32_at_most(t: np.ndarray) -> np.ndarray:
    """The largest float32 <= each float64 value."""
    t = np.asarray(t, dtype=np.float64)
    down = t.astype(np.float32)
    above = down.astype(np.float64) > t
    return np.where(above, np.nextafter(down, np.float32(-np.inf)), down).astype(np.float32)


def export_arrays(model: Any) -> dict[str, np.ndarray]:
    """The node arrays of a fitted ``RandomForestClassifier`` (binary, classes 0 = Cross and 1)."""
    classes = [int(c) for c in model.classes_]
    if sorted(classes) != [0, 1] or getattr(model, "n_outputs_", 1) != 1:
        raise ValueError(f"a binary classifier of labels 0 (Cross) and 1 is needed, got classes {classes}")
    cross = classes.index(CROSS)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("feature", "threshold", "left", "right", "p_cross")}
    roots, offset = [], 0
    for estimator in model.estimators_:
        tree = estimator.tree_
        n = tree.node_count
        leaf = tree.children_left == -1
        value = tree.value[:, 0, :].astype(np.float64)
        # Normalised as sklearn's predict_proba does (value holds counts or fractions by version).
        fraction = value[:, cross] / value.sum(axis=1)
        parts["feature"].append(np.where(leaf, -1, tree.feature).astype(np.int32))
        parts["threshold"].append(np.where(leaf, np.float32(0.0), f32_at_most(tree.threshold)))
        parts["left"].append(np.where(leaf, -1, tree.children_left + offset).astype(np.int32))
        parts["right"].append(np.where(leaf, -1, tree.children_right + offset).astype(np.int32))
        parts["p_cross"].append(fraction.astype(np.float32))
        roots.append(offset)
        offset += n
    arrays = {f"forest.{k}": np.concatenate(v) for k, v in parts.items()}
    arrays["forest.roots"] = np.asarray(roots, dtype=np.int32)
    return arrays


def forest_config(features: dict[str, Any], trees: int, threshold: float = 0.5, trained_on: str = "") -> dict[str, Any]:
    return {"format_version": FORMAT_VERSION, "network": FOREST, "features": features, "trees": trees,
            "threshold": threshold, "trained_on": trained_on}


MAX_LIGHT_CLASSES = 16  # the engine's bound on L (AtteNet's own limit on classes)


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    """A JSON number the engine reads as a finite f32."""
    return (_is_int(value) or isinstance(value, float)) and math.isfinite(value) and abs(value) <= F32_MAX


def _feature_problems(features: Any) -> list[str]:
    """The engine's checks of a forest's ``features`` object, every problem at once."""
    if not isinstance(features, dict):
        return [f"features must be an object, got {features!r}"]
    problems = []
    unknown = sorted(set(features) - set(DEFAULT_FEATURES))
    if unknown:
        problems.append(f"unknown fields {unknown}")
    version = features.get("version")
    if isinstance(version, bool) or version != FEATURE_VERSION:
        problems.append(f"version must be {FEATURE_VERSION}, got {version!r}")
    values = {**DEFAULT_FEATURES, **features}
    for name, most in (("objects", MAX_SIZE), ("light_classes", MAX_LIGHT_CLASSES)):
        if not _is_int(values[name]) or not 0 <= values[name] <= most:
            problems.append(f"{name} must be an integer in 0..={most}, got {values[name]!r}")
    if not _is_number(values["horizon"]) or values["horizon"] <= 0:
        problems.append(f"horizon must be a finite number > 0 (seconds), got {values['horizon']!r}")
    if not _is_number(values["margin"]) or values["margin"] < 0:
        problems.append(f"margin must be a finite number >= 0 (metres), got {values['margin']!r}")
    corridor = values["corridor"]
    bounds = ("x_min", "x_max", "y_min", "y_max")
    if not isinstance(corridor, dict):
        problems.append(f"corridor must be an object, got {corridor!r}")
    else:
        unknown = sorted(set(corridor) - set(bounds))
        if unknown:
            problems.append(f"unknown corridor fields {unknown}")
        bad = [b for b in bounds if not _is_number(corridor.get(b))]
        if bad:
            problems.append(f"corridor needs finite numbers {bad}, got {corridor!r}")
        elif not (corridor["x_min"] < corridor["x_max"] and corridor["y_min"] < corridor["y_max"]):
            problems.append(f"corridor needs x_min < x_max and y_min < y_max, got {corridor!r}")
    return problems


def check_forest_config(data: Any) -> dict[str, Any]:
    """A forest config as the engine reads it (docs/contract.md, "Config"); raises ConfigError listing
    every problem. Returns it with the defaults filled in."""
    if not isinstance(data, dict):
        raise ConfigError("forest config must be a JSON object")
    problems = []
    keys = {"format_version", "network", "features", "trees", "threshold", "trained_on"}
    unknown = sorted(set(data) - keys)
    if unknown:
        problems.append(f"unknown fields {unknown}")
    version = data.get("format_version")
    if isinstance(version, bool) or version != FORMAT_VERSION:
        problems.append(f"format_version must be {FORMAT_VERSION}, got {version!r}")
    if data.get("network") != FOREST:
        problems.append(f"network must be {FOREST!r}, got {data.get('network')!r}")
    trees = data.get("trees")
    if not _is_int(trees) or not 1 <= trees <= MAX_SIZE:
        problems.append(f"trees must be an integer in 1..={MAX_SIZE}, got {trees!r}")
    threshold = data.get("threshold", 0.5)
    if not _is_number(threshold) or not 0.0 <= threshold <= 1.0:
        problems.append(f"threshold must be a number in [0, 1], got {threshold!r}")
    if not isinstance(data.get("trained_on", ""), str):
        problems.append(f"trained_on must be a string, got {data['trained_on']!r}")
    if "features" not in data:
        problems.append("missing features")
    else:
        problems += [f"features: {p}" for p in _feature_problems(data["features"])]
    if problems:
        raise ConfigError("invalid forest config: " + "; ".join(problems))
    return {"threshold": 0.5, "trained_on": "", **data, "features": {**DEFAULT_FEATURES, **data["features"]}}


def write_forest(path: Path, model: Any, features: dict[str, Any], threshold: float = 0.5,
                 trained_on: str = "") -> dict[str, np.ndarray]:
    """Export a fitted model as a forest weight file; returns the arrays written."""
    if model.n_features_in_ != feature_count(features):
        raise ValueError(f"the model reads {model.n_features_in_} features, the feature config gives "
                         f"{feature_count(features)}")
    arrays = export_arrays(model)
    config = forest_config(features, len(model.estimators_), threshold, trained_on)
    write_safetensors(path, {k: torch.from_numpy(v) for k, v in arrays.items()}, {"config": json.dumps(config)})
    return arrays


def read_forest(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The node arrays and config of a forest weight file."""
    tensors, metadata = read_safetensors(path)
    config = json.loads(metadata["config"])
    if config.get("network") != FOREST:
        raise ValueError(f"{path} holds a {config.get('network')} network, not a forest")
    return {k: t.numpy() for k, t in tensors.items()}, config


def predict_proba_cross(arrays: dict[str, np.ndarray], x: np.ndarray) -> np.ndarray:
    """P(cross) [B] of features ``x [B, n]`` from the node arrays alone: every sample walks
    every tree (``x[feature] <= threshold`` goes left) in float32, leaves averaged in float64."""
    x = np.asarray(x, dtype=np.float32)
    feature, threshold = arrays["forest.feature"], arrays["forest.threshold"]
    left, right, p_cross = arrays["forest.left"], arrays["forest.right"], arrays["forest.p_cross"]
    rows = np.arange(x.shape[0])
    total = np.zeros(x.shape[0])
    for root in arrays["forest.roots"]:
        node = np.full(x.shape[0], root, dtype=np.int64)
        for _ in range(feature.shape[0] + 1):
            inner = feature[node] >= 0
            if not inner.any():
                break
            f = np.where(inner, feature[node], 0)
            go_left = x[rows, f] <= threshold[node]
            node = np.where(inner, np.where(go_left, left[node], right[node]), node)
        else:
            raise ValueError("a tree does not end in leaves")
        total += p_cross[node].astype(np.float64)
    return total / len(arrays["forest.roots"])
