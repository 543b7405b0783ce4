"""JointMap: joint names of a JointState <-> one pose array per limb, every malformed input named."""

import numpy as np
import pytest

from human_limits_ros.joint_map import JointMap
from human_limits_ros.limbs import LIMBS

ARM = LIMBS["left_arm"].dof_names
LEG = LIMBS["right_leg"].dof_names


@pytest.fixture(scope="module")
def joint_map() -> JointMap:
    return JointMap.build(list(LIMBS))


def test_default_names_are_the_limb_table(joint_map):
    assert joint_map.limbs == tuple(LIMBS)
    for name, spec in LIMBS.items():
        assert joint_map.names(name) == spec.dof_names


def test_split_takes_any_subset_in_any_order_and_ignores_extra_joints(joint_map, rng):
    arm, leg = rng.uniform(0, 1, 4), rng.uniform(0, 1, 6)
    names = ["gripper", *LEG, *ARM, "head_pan"]
    values = [np.nan, *leg, *arm, 7.0]  # a NaN in a joint of no served limb is not this node's business
    order = rng.permutation(len(names))
    poses = joint_map.split([names[i] for i in order], [values[i] for i in order])
    assert list(poses) == ["left_arm", "right_leg"]  # the map's limb order
    np.testing.assert_array_equal(poses["left_arm"], arm)
    np.testing.assert_array_equal(poses["right_leg"], leg)


def test_remapped_names_replace_the_defaults():
    urdf = ("l_shoulder_yaw", "l_shoulder_pitch", "l_shoulder_roll", "l_elbow")
    joint_map = JointMap.build(["left_arm", "right_leg"], {"left_arm": urdf})
    assert joint_map.names("left_arm") == urdf and joint_map.names("right_leg") == LEG
    poses = joint_map.split(list(urdf), [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(poses["left_arm"], [0.1, 0.2, 0.3, 0.4])
    with pytest.raises(ValueError, match="no joints of a served limb"):
        joint_map.split(list(ARM), [0.1, 0.2, 0.3, 0.4])


def test_join_and_replace_reverse_split(joint_map, rng):
    poses = {"right_leg": rng.uniform(0, 1, 6), "left_arm": rng.uniform(0, 1, 4)}
    names, values = joint_map.join(poses)
    assert names == [*LEG, *ARM]
    back = joint_map.split(names, values)
    for limb, q in poses.items():
        np.testing.assert_array_equal(back[limb], q)
    state_names = ["head_pan", *ARM]
    replaced = joint_map.replace(state_names, [9.0, 0, 0, 0, 0], {"left_arm": poses["left_arm"]})
    np.testing.assert_array_equal(replaced, [9.0, *poses["left_arm"]])


def test_join_and_replace_refuse_values_that_are_not_one_per_joint(joint_map):
    with pytest.raises(ValueError, match=r"left_arm: need 4 joint values .*got \(2,\)"):
        joint_map.join({"left_arm": [1.0, 2.0]})
    with pytest.raises(ValueError, match=r"left_arm: need 4 joint values .*got \(\)"):
        joint_map.replace(list(ARM), [0.0] * 4, {"left_arm": np.array(0.5)})
    with pytest.raises(ValueError, match="left_arm: the names lack left_elbow"):
        joint_map.replace(list(ARM[:3]), [0.0] * 3, {"left_arm": np.zeros(4)})


@pytest.mark.parametrize(
    ("names", "values", "message"),
    [
        ([], [], "empty joint state"),
        (list(ARM), [0.1, 0.2, 0.3], "4 joint names but 3 positions"),
        ([*ARM, ARM[0]], [0.1] * 5, f"duplicate joint names: {ARM[0]}"),
        (list(ARM[:3]), [0.1] * 3, "left_arm: joints only partly present, missing left_elbow"),
        (list(ARM), [0.1, np.nan, 0.3, 0.4], "left_arm: positions not finite: left_shoulder_x = nan"),
        (list(ARM), [0.1, 0.2, np.inf, 0.4], "left_arm: positions not finite: left_shoulder_y = inf"),
        (["gripper", "head_pan"], [0.1, 0.2], "no joints of a served limb"),
    ],
)
def test_malformed_states_are_named(joint_map, names, values, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        joint_map.split(names, values)


def test_values_are_named_in_messages(joint_map):
    with pytest.raises(ValueError, match="4 joint names but 0 efforts"):
        joint_map.split(list(ARM), [], what="efforts")


@pytest.mark.parametrize(
    ("limbs", "names", "message"),
    [
        ([], {}, "no limbs to serve"),
        (["left_arm", "left_arm"], {}, "limb listed twice: left_arm"),
        (["left_wing"], {}, "unknown limb 'left_wing'"),
        (["left_arm"], {"right_leg": LEG}, "joint names given for limbs not served: right_leg"),
        (["left_arm"], {"left_arm": ("a", "b", "c")}, "left_arm: needs 4 joint names"),
        (["left_arm"], {"left_arm": ("a", "b", "c", "")}, "non-empty"),
        (["left_arm"], {"left_arm": ("a", "b", "c", " d")}, "without surrounding blanks"),
        (["left_arm", "right_arm"], {"left_arm": ("a", "b", "c", "right_elbow")}, "used twice: right_elbow"),
    ],
)
def test_bad_maps_are_refused(limbs, names, message):
    with pytest.raises(ValueError, match=message):
        JointMap.build(limbs, names)


def test_unserved_limb_is_named(joint_map):
    with pytest.raises(ValueError, match="limb 'left_wing' is not served; served: left_arm"):
        joint_map.names("left_wing")
