"""Library results as ROS messages: float64[] fields, a judgement as LimbChecks, and their words for people.
Real shipped networks and the package's generated messages."""

from __future__ import annotations

import numpy as np

from human_limits_ros.joint_map import JointMap
from human_limits_ros.messages import describe_checks, float_array, limb_check
from human_limits_ros.msg import LimbCheck


def test_float_array_is_a_float64_field_of_the_values_in_row_major_order():
    converted = float_array(np.arange(6, dtype=np.float32).reshape(2, 3)[:, ::2])  # float32, not contiguous
    assert converted.typecode == "d"
    assert list(converted) == [0.0, 2.0, 3.0, 5.0]
    assert list(LimbCheck(positions=float_array(np.array([0.5, -1.0]))).positions) == [0.5, -1.0]


def test_a_limb_check_carries_its_poses_judgement(models, rng):
    """Each pose's LimbCheck holds the judgement's verdicts, C and gradient of that pose, under the map's names;
    judged without gradient, an empty one."""
    model, joint_map = models("left_arm"), JointMap.build(["left_arm"])
    poses = model.spec.sample_box(30, rng)
    poses[::5, 2] = model.spec.upper[2] + 0.2  # some outside the box
    judgement = joint_map.judge(model, poses, with_gradient=True)
    names = joint_map.names("left_arm")
    boxes = set()
    for index, pose in enumerate(poses):
        check = limb_check(judgement, names, pose, index)
        boxes.add(check.in_box)
        assert check.limb == "left_arm" and list(check.joint_names) == list(names)
        np.testing.assert_array_equal(check.positions, pose)
        assert check.value == judgement.value[index] and check.safety_margin == model.default_margin
        verdicts = (judgement.in_box[index], judgement.valid[index], judgement.safe[index])
        assert (check.in_box, check.valid, check.safe) == verdicts
        np.testing.assert_array_equal(check.gradient, judgement.gradient[index])
    assert boxes == {True, False}  # poses inside the box and outside it
    assert len(limb_check(joint_map.judge(model, poses), names, poses[0]).gradient) == 0


def test_checks_are_described_by_verdict_in_radians_and_degrees():
    checks = [LimbCheck(limb="left_arm", in_box=False, value=-0.1),
              LimbCheck(limb="right_arm", in_box=True, valid=False, value=-0.01),
              LimbCheck(limb="left_leg", in_box=True, valid=True, safe=False, value=0.02),
              LimbCheck(limb="right_leg", in_box=True, valid=True, safe=True, value=0.2)]  # fmt: skip
    assert describe_checks(checks) == (
        "left_arm outside the box (C = -0.1000 rad (-5.73°)); right_arm invalid (C = -0.0100 rad (-0.57°)); "
        "left_leg valid, within the safety margin (C = +0.0200 rad (+1.15°)); "
        "right_leg safe (C = +0.2000 rad (+11.46°))"
    )
