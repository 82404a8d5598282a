"""ff_control parameter table and its validation (ff_control.params)."""

import math

import pytest
import yaml

from ff_control.errors import ParameterError
from ff_control.params import PARAMETERS, SPECS, check_change, defaults, validate
from support import CELL_YAML


def cell_block():
    return yaml.safe_load(CELL_YAML.read_text())["ff_control"]["ros__parameters"]


def test_cell_yaml_block_is_valid_and_declared():
    block = cell_block()
    config = validate(block)
    assert set(block) == set(SPECS), set(SPECS) ^ set(block)
    assert config.force_limit == 200.0 and config.moment_limit == 20.0
    assert config.max_step_linear == pytest.approx(0.015)
    assert config.max_step_angular == pytest.approx(math.radians(0.5))


def test_defaults_are_valid_and_every_spec_documented():
    validate(defaults())
    for spec in PARAMETERS:
        assert spec.description
        if spec.kind in ("float", "int", "float_array"):
            assert spec.low is not None and spec.high is not None


@pytest.mark.parametrize("name, value, match", [
    ("force_limit", 5000.0, r"force_limit = 5000.0 outside \[1.0, 2000.0\]"),
    ("sensor_timeout", 0.0, r"sensor_timeout = 0.0 outside \[0.005, 5.0\]"),
    ("kp_force", [1e-5, 1e-5], "kp_force has 2 values, want 3"),
    ("kp_moment", [0.0, 0.0, 0.0, 0.5], r"kp_moment\[3\] = 0.5 outside \[0.0, 0.1\]"),
    ("pose_source", "tf", "pose_source = 'tf' is not one of"),
    ("wait_for_completion", 1, "wait_for_completion = 1 is not true or false"),
    ("integral_window", 2.5, "integral_window = 2.5 is not an integer"),
    ("tool_weight", float("nan"), "tool_weight = nan is not finite"),
    ("no_such", 1, "unknown ff_control parameters"),
])
def test_out_of_range_is_refused_with_value_and_limit(name, value, match):
    with pytest.raises(ParameterError, match=match):
        validate({name: value})


def test_live_changes_allowed_while_a_goal_runs():
    config = validate({})
    changed = check_change(config, {"kp_force": [1e-4, 1e-4, 1e-4], "deadband_force": 1.0},
                           goal_active=True)
    assert changed.kp_force == (1e-4, 1e-4, 1e-4)
    assert changed.deadband_force == 1.0


def test_structural_changes_refused_while_a_goal_runs():
    config = validate({})
    with pytest.raises(ParameterError, match=r"\['integral_window', 'pose_source'\]"):
        check_change(config, {"pose_source": "controller", "integral_window": 5},
                     goal_active=True)
    # The same value is not a change.
    check_change(config, {"force_offset": [-12.5, 0.0, -20.0]}, goal_active=True)
    # Without a goal, structural changes are fine.
    assert check_change(config, {"pose_source": "controller"}, False).pose_source == \
        "controller"
