import numpy as np
import pytest

from human_limits_ros.limbs import LIMBS, TWO_PI, get_limb, wrapped_angle, wrapped_difference


def test_four_limbs_with_axis_names():
    assert list(LIMBS) == ["left_arm", "right_arm", "left_leg", "right_leg"]
    assert LIMBS["left_arm"].dof_names == ("left_shoulder_z", "left_shoulder_x", "left_shoulder_y", "left_elbow")
    assert LIMBS["right_leg"].dof_names == tuple(
        f"right_{n}" for n in ("hip_z", "hip_x", "hip_y", "knee", "ankle_x", "ankle_y")
    )


def test_right_box_is_the_mirrored_left_box():
    left, right = LIMBS["left_arm"], LIMBS["right_arm"]
    np.testing.assert_allclose(right.lower, [0, 0, -np.pi / 3, 0])
    np.testing.assert_allclose(right.upper, [2 * np.pi, 2 * np.pi, 2 * np.pi / 3, np.pi])
    inside_left = np.array([[1.0, 2.0, -2.0, 3.0]])
    assert left.in_box(inside_left)[0] and right.in_box(right.to_canonical(inside_left))[0]


def test_box_bounds_only_the_bounded_dofs():
    spec = LIMBS["left_arm"]
    assert spec.in_box(np.array([[-0.5, 7.0, 0.0, 1.0]]))[0]  # shoulder z/x are full circles
    assert not spec.in_box(np.array([[0.0, 0.0, 0.0, -0.1]]))[0]  # elbow hyperextended
    assert spec.in_box(np.array([[0.0, 0.0, np.pi / 3, np.pi]]))[0]  # closed at the edges


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_a_full_circle_dof_that_is_not_a_number_is_outside_the_box(value):
    spec = LIMBS["left_arm"]
    assert not spec.in_box(np.array([[value, 0.0, 0.0, 1.0]]))[0]
    assert not spec.in_box(np.array([[0.0, 0.0, 0.0, value]]))[0]


def test_a_wrapped_angle_lies_in_zero_to_two_pi():
    angles = np.array([-1e-17, -TWO_PI, TWO_PI, 7.0, -0.5, 0.0])
    wrapped = wrapped_angle(angles)
    assert np.all((wrapped >= 0.0) & (wrapped < TWO_PI))
    np.testing.assert_allclose(wrapped, [0.0, 0.0, 0.0, 7.0 - TWO_PI, TWO_PI - 0.5, 0.0])
    assert np.mod(-1e-17, TWO_PI) == TWO_PI  # what np.mod alone gives


def test_unknown_limb_names_the_choices():
    with pytest.raises(ValueError, match="left_arm, right_arm, left_leg, right_leg"):
        get_limb("tail")


def test_table_is_read_only():
    with pytest.raises(ValueError):
        LIMBS["left_arm"].lower[0] = 1.0


def test_a_wrapped_difference_goes_the_short_way_round_only_where_periodic():
    a, b = np.array([[np.pi - 0.1, 0.1, 3.0]]), np.array([[-np.pi + 0.1, 2 * np.pi, -3.0]])
    periodic = np.array([True, True, False])
    assert wrapped_difference(a, b, periodic) == pytest.approx(np.array([[-0.2, 0.1, 6.0]]))
    assert wrapped_difference(a, b) == pytest.approx(np.array([[-0.2, 0.1, 6.0 - 2 * np.pi]]))
    difference = wrapped_difference(np.linspace(-20, 20, 401), 0.0)
    assert difference.min() >= -np.pi and difference.max() < np.pi
