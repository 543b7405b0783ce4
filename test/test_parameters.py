"""The node's parameter table: the shipped YAML's defaults, each value's range check and the cross-checks of
``Settings.from_parameters`` (over DDS: test_node, test_node_urdf)."""

from __future__ import annotations

import math
import re
import sys

import numpy as np
import pytest
import yaml

from human_limits_ros.model import MARGIN_RANGE, check_margin
from human_limits_ros.parameters import PARAMETERS, PARAMETERS_BY_NAME, POSITIVE, Interval, Settings
from human_limits_ros.testing import default_params_file

DEFAULTS = {spec.name: spec.default for spec in PARAMETERS}


def flatten(tree: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        flat |= flatten(value, f"{name}.") if isinstance(value, dict) else {name: value}
    return flat


def test_parameter_file_holds_every_default():
    """The shipped YAML is the documentation of the defaults: it must say what the code declares."""
    tree = yaml.safe_load(default_params_file().read_text())
    values = flatten(tree["/**/human_limits"]["ros__parameters"])
    assert values == {spec.name: spec.default for spec in PARAMETERS}


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("simulate.margin", 0.7,
         "parameter simulate.margin: must be in [-0.08726646259971647, 0.5235987755982988] rad, got 0.7"),
        ("simulate.margin", math.nan, "must be in [-0.08726646259971647, 0.5235987755982988] rad, got nan"),
        ("ik.restarts", 0, "parameter ik.restarts: must be an integer in [1, 64], got 0"),
        ("simulate.exploration.seed", -1, "parameter simulate.exploration.seed: must be an integer >= 0, got -1"),
        ("simulate.max_effort", math.inf, "parameter simulate.max_effort: must be > 0 and finite, got inf"),
        ("simulate.gravity", [0.0, -9.81], "parameter simulate.gravity: must be 3 numbers, each finite"),
        ("limbs", ["left_arm", "left_arm"], "must be a non-empty list of distinct limbs from ['left_arm'"),
        ("simulate.frame_id", "", "parameter simulate.frame_id: must be non-empty, got ''"),
        ("limbs", None, "parameter limbs: not set"),
        ("simulate.dt", 1e-9, "parameter simulate.dt: must be in [0.0001, 0.01] s, got 1e-09"),
    ],
)
def test_a_value_outside_its_range_is_refused_with_what_it_must_be(name, value, message):
    spec = PARAMETERS_BY_NAME[name]
    assert spec.check(spec.default) == spec.default
    with pytest.raises(ValueError) as refused:
        spec.check(value)
    assert message in str(refused.value)


def test_a_bound_a_refusal_prints_is_accepted_when_read_back():
    """0.523599, the short form of 30 degrees in radians, lies beyond it and was refused."""
    spec = PARAMETERS_BY_NAME["simulate.margin"]
    with pytest.raises(ValueError) as refused:
        spec.check(0.7)
    printed = re.search(r"\[(\S+), (\S+)\]", str(refused.value)).groups()
    assert [spec.check(float(bound)) for bound in printed] == list(MARGIN_RANGE)
    assert check_margin(float(printed[1])) == MARGIN_RANGE[1]


def test_an_interval_is_checked_worded_and_described_as_one_range():
    """Open ends excluded, infinite ends meaning finite; the descriptor's range closed, DBL_MAX for infinity."""
    assert not POSITIVE.contains(0.0) and POSITIVE.contains([1e-300, 2.0]) and not POSITIVE.contains(math.inf)
    assert POSITIVE.words() == "> 0 and finite"
    assert Interval(0.0, 0.5, high_open=True, unit="rad").words() == "in [0, 0.5) rad"
    assert Interval(1, integer=True).words() == "an integer >= 1"
    (floating,) = POSITIVE.range_fields()["floating_point_range"]
    assert (floating.from_value, floating.to_value) == (0.0, sys.float_info.max)
    (integer,) = Interval(1, integer=True).range_fields()["integer_range"]
    assert (integer.from_value, integer.to_value, integer.step) == (1, 2**63 - 1, 1)


def test_settings_are_the_defaults_and_refuse_parameters_that_disagree():
    settings = Settings.from_parameters(DEFAULTS)
    assert settings.joint_map.limbs == tuple(DEFAULTS["limbs"]) and settings.simulation.limbs == ("left_arm",)
    np.testing.assert_array_equal(settings.simulation.initial_positions["left_arm"],
                                  DEFAULTS["simulate.initial_positions.left_arm"])  # fmt: skip
    for changes, message in [
        ({"simulate.publish_rate": 1000.0, "simulate.dt": 0.01}, "at most 1 / simulate.dt = 100 Hz, got 1000"),
        ({"simulate.limbs": ["left_leg"], "limbs": ["left_arm"]}, "simulate.limbs: left_leg not among the served"),
        ({"simulate.initial_positions.left_arm": [0.0, 0.0, 2.0, 0.5]}, "outside the training box in left_shoulder_y"),
        ({"urdf.id": "b1"}, "parameter urdf.id: set without a URDF"),
        ({"limbs": ["left_arm"], "joints.left_leg": ["a", "a", "b", "c", "d", "e"]},  # not served, checked all the same
         "parameters joints.*: joint names used twice: a"),
    ]:
        with pytest.raises(ValueError) as refused:
            Settings.from_parameters(DEFAULTS | changes)
        assert message in str(refused.value), changes
