import numpy as np
import pytest

from human_limits_ros.kinematics import axis_rotation, check_poses, forward_kinematics
from human_limits_ros.limbs import LIMBS

MIRROR = np.diag([-1.0, 1.0, 1.0])


def conventions_points(kind: str, q: np.ndarray, lengths) -> list[np.ndarray]:
    """docs/conventions.md written out with explicit rotation matrices, as an independent reference."""
    rx, ry, rz = (lambda a, axis=axis: axis_rotation(axis, a) for axis in range(3))
    shoulder = rz(q[:, 0]) @ rx(-q[:, 1]) @ ry(q[:, 2])
    first = shoulder @ np.array([0.0, -lengths[0], 0.0])
    if kind == "arm":
        return [first, first + shoulder @ rx(q[:, 3]) @ np.array([0.0, -lengths[1], 0.0])]
    shank = shoulder @ rx(-q[:, 3])
    heel = first + shank @ np.array([0.0, -lengths[1], 0.0])
    toe = heel + shank @ rx(q[:, 4]) @ ry(q[:, 5]) @ np.array([0.0, 0.0, -lengths[2]])
    return [first, heel, toe]


@pytest.mark.parametrize("name", list(LIMBS))
def test_points_follow_the_conventions(name, rng):
    spec = LIMBS[name]
    q = spec.sample_box(500, rng)
    points, _ = forward_kinematics(spec, q)
    assert points.shape == (500, len(spec.point_names), 3)
    np.testing.assert_allclose(points[:, 0], 0.0)
    for k, expected in enumerate(conventions_points(spec.kind, q, spec.segment_lengths)):
        np.testing.assert_allclose(points[:, k + 1], expected, atol=1e-12)


@pytest.mark.parametrize("kind", ["arm", "leg"])
def test_right_limb_is_the_mirror_of_the_left(kind, rng):
    left, right = LIMBS[f"left_{kind}"], LIMBS[f"right_{kind}"]
    q = right.sample_box(500, rng)
    right_points, _ = forward_kinematics(right, q)
    left_points, _ = forward_kinematics(left, right.to_canonical(q))
    np.testing.assert_allclose(right_points @ MIRROR, left_points, atol=1e-12)
    np.testing.assert_allclose(right.root @ MIRROR, left.root)


@pytest.mark.parametrize("name", list(LIMBS))
def test_jacobian_matches_finite_differences(name, rng):
    spec = LIMBS[name]
    q = spec.sample_box(200, rng)
    _, jac = forward_kinematics(spec, q, jacobian=True)
    step = 1e-6
    for dof in range(spec.n_dof):
        delta = np.zeros(spec.n_dof)
        delta[dof] = step
        numeric = (forward_kinematics(spec, q + delta)[0] - forward_kinematics(spec, q - delta)[0]) / (2 * step)
        np.testing.assert_allclose(jac[..., dof], numeric, atol=1e-8)


def test_neutral_arm_hangs_down():
    spec = LIMBS["left_arm"]
    points, _ = forward_kinematics(spec, np.zeros((1, 4)), lengths=[0.3, 0.25])
    np.testing.assert_allclose(points[0], [[0, 0, 0], [0, -0.3, 0], [0, -0.55, 0]], atol=1e-15)


@pytest.mark.parametrize(
    ("poses", "message"),
    [
        (np.zeros((3, 5)), "shape"),
        (np.zeros(4), "shape"),
        (np.array([[0, np.nan, 0, 0]]), "NaN"),
        (np.array([[0, 0, np.inf, 0]]), "inf"),
        (np.array([[0, 0, 1j, 0]]), "real numbers"),
    ],
)
def test_bad_poses_are_refused(poses, message):
    with pytest.raises(ValueError, match=message):
        check_poses(LIMBS["left_arm"], poses)


@pytest.mark.parametrize("lengths", [[0.3, -0.1], [np.inf, 0.27], [0.3, np.nan]])
def test_bad_lengths_are_refused(lengths):
    with pytest.raises(ValueError, match="positive, finite segment lengths"):
        forward_kinematics(LIMBS["left_arm"], np.zeros((1, 4)), lengths=lengths)


@pytest.mark.parametrize("poses", [np.zeros((2, 5)), np.zeros((2, 3)), np.zeros(4), np.array([[0, np.nan, 0, 0]])])
def test_forward_kinematics_refuses_poses_that_are_not_the_limbs(poses):
    """The compiled chain reads one axis per column: five columns on an arm read past its four (a crash)."""
    with pytest.raises(ValueError, match="left_arm"):
        forward_kinematics(LIMBS["left_arm"], poses)
