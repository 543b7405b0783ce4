"""The poses handed back at a margin for the survey to judge: real projections and IK answers of a shipped
network, from starts and targets drawn once."""

import numpy as np
import pytest

from human_limits_ros.handed_back import handed_back_poses
from human_limits_ros.ik import ROUND_OFF
from human_limits_ros.model import load_limb_model
from human_limits_ros.sampling import oracle_valid


@pytest.mark.parametrize("name", ["left_arm", "right_leg"])
def test_each_kind_is_handed_back_at_the_margin_from_the_same_starts(name, oracle):
    model = load_limb_model(name)
    spec, margin = model.spec, model.safety_margin
    at = handed_back_poses(model, oracle, np.random.default_rng(11), projections=200, ik_targets=60, ik_restarts=2)
    poses = at(margin)
    assert {kind: len(q) for kind, q in poses.items()} == {
        "projection_uniform_invalid": 200, "projection_perturbed_valid": 200, "ik": 60}  # fmt: skip
    for q in poses.values():
        assert spec.in_box(q).all() and np.all(model.value(q) >= margin - ROUND_OFF)
    # the projections start from oracle-invalid poses: most come back oracle-valid at the safety margin
    assert np.mean(oracle_valid(oracle, spec, poses["projection_uniform_invalid"])) > 0.95
    again = at(margin)  # every candidate judged on the same starts and targets
    assert all(np.array_equal(again[kind], q) for kind, q in poses.items())
