"""The config is the weight file's contract: strict parsing, explicit defaults."""

import json
from pathlib import Path

import pytest

from streetcross_ref import ConfigError, IATCNNConfig
from streetcross_ref.config import config_from_dict

REQUIRED = {"format_version": 1, "network": "ia_tcnn", "profile": "xy", "n_max": 5, "t_obs": 8, "t_pred": 12}
DEFAULTS = {
    "variant": "ia_tcnn",
    "kernel": 30,
    "filters": 128,
    "convs_per_block": 1,
    "mask_channel": True,
    "residual": True,
    "origin": "robot",
    "input_scale": 1.0,
    "trained_on": "",
}
SPEC_KEYS = [
    "format_version", "network", "variant", "profile", "n_max", "t_obs", "t_pred", "kernel",
    "filters", "convs_per_block", "mask_channel", "residual", "origin", "input_scale", "trained_on",
]


def test_defaults_are_filled_and_written_explicitly():
    config = IATCNNConfig.from_dict(REQUIRED)
    assert config.to_dict() == {**REQUIRED, **DEFAULTS}
    assert list(config.to_dict()) == SPEC_KEYS


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"variant": "ia_linconv", "profile": "pose", "residual": False, "mask_channel": False},
        {"variant": "ia_drestcnn", "convs_per_block": 3, "origin": "centroid", "input_scale": 0.25},
        {"trained_on": "eth_ucy/zara1", "kernel": 7, "filters": 16},
    ],
)
def test_json_round_trip(overrides):
    config = IATCNNConfig.from_dict({**REQUIRED, **overrides})
    assert IATCNNConfig.from_json(config.to_json()) == config
    assert json.loads(config.to_json()) == config.to_dict()


def test_integer_scale_is_accepted_as_float():
    config = IATCNNConfig.from_dict({**REQUIRED, "input_scale": 2})
    assert config.input_scale == 2.0 and isinstance(config.input_scale, float)


def test_unknown_field_is_an_error_naming_it():
    with pytest.raises(ConfigError, match="dropout"):
        IATCNNConfig.from_dict({**REQUIRED, "dropout": 0.1})


@pytest.mark.parametrize("missing", ["profile", "n_max", "t_obs", "t_pred", "format_version", "network"])
def test_missing_required_field(missing):
    data = {k: v for k, v in REQUIRED.items() if k != missing}
    with pytest.raises(ConfigError, match=missing):
        IATCNNConfig.from_dict(data)


@pytest.mark.parametrize(
    "bad",
    [
        {"format_version": 2},
        {"format_version": True},
        {"network": "attenet"},
        {"variant": "ia_lstm"},
        {"profile": "xyz"},
        {"origin": "world"},
        {"n_max": 0},
        {"kernel": 2.0},
        {"filters": True},
        {"mask_channel": 1},
        {"input_scale": 0.0},
        {"input_scale": float("inf")},
        {"trained_on": 3},
        {"variant": "ia_linconv", "convs_per_block": 2},
    ],
)
def test_invalid_values_are_rejected(bad):
    with pytest.raises(ConfigError):
        IATCNNConfig.from_dict({**REQUIRED, **bad})


def test_every_problem_is_reported_at_once():
    with pytest.raises(ConfigError) as error:
        IATCNNConfig.from_dict({**REQUIRED, "n_max": 0, "origin": "world", "extra": 1})
    message = str(error.value)
    assert "n_max" in message and "origin" in message and "extra" in message


def test_derived_sizes():
    pose = IATCNNConfig.from_dict({**REQUIRED, "profile": "pose", "n_max": 4, "t_obs": 10, "t_pred": 8})
    assert (pose.features, pose.head_params, pose.in_channels, pose.length) == (5, 10, 24, 18)
    xy = IATCNNConfig.from_dict({**REQUIRED, "mask_channel": False})
    assert (xy.features, xy.head_params, xy.in_channels, xy.length) == (2, 6, 10, 20)


def test_frame_interval_is_written_only_when_set_and_must_be_positive():
    """``frame_interval`` (seconds between frames, the engine's spacing check): absent by default, strict when given."""
    plain = IATCNNConfig.from_dict(REQUIRED)
    assert plain.frame_interval is None and "frame_interval" not in plain.to_dict()
    timed = IATCNNConfig.from_dict({**REQUIRED, "frame_interval": 0.4})
    assert timed.to_dict()["frame_interval"] == 0.4
    assert IATCNNConfig.from_dict(json.loads(timed.to_json())) == timed
    for bad in (-1.0, 0.0, float("inf"), "0.4"):
        with pytest.raises(ConfigError, match="frame_interval"):
            IATCNNConfig.from_dict({**REQUIRED, "frame_interval": bad})


BAD_CONFIGS = json.loads((Path(__file__).resolve().parents[2] / "tests" / "data" / "bad_configs.json").read_text())


@pytest.mark.parametrize("case", BAD_CONFIGS["cases"], ids=[case["name"] for case in BAD_CONFIGS["cases"]])
def test_shared_bad_config_is_refused_naming_every_field(case):
    """The engine's fixture (tests/config_fixture.rs): the reference refuses the same configs, all problems at once."""
    with pytest.raises(ConfigError) as error:
        config_from_dict(case["config"])
    message = str(error.value)
    missing = [field for field in case["fields"] if field not in message]
    assert not missing, f"{message!r} does not name {missing}"
