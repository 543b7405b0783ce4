"""directions.coordinates against kinematics.forward_kinematics: the pose back from a pose's segment directions,
inside the box and at the degenerate poses (docs/urdf.md)."""

from __future__ import annotations

import numpy as np
import pytest

from human_limits_ros.directions import coordinates
from human_limits_ros.kinematics import forward_kinematics
from human_limits_ros.limbs import LIMBS, TWO_PI


def fk_directions(spec, q: np.ndarray) -> np.ndarray:
    """This package's segment directions of q, from kinematics.forward_kinematics itself."""
    points, _ = forward_kinematics(spec, np.atleast_2d(q))
    vectors = np.diff(points, axis=1)
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)


@pytest.mark.parametrize("name", list(LIMBS))
def test_coordinates_invert_forward_kinematics_inside_the_box(name, rng):
    spec = LIMBS[name]
    q = spec.sample_box(5000, rng)
    back = coordinates(spec, fk_directions(spec, q))
    difference = back - q
    difference[:, spec.periodic] = (difference[:, spec.periodic] + np.pi) % TWO_PI - np.pi
    assert np.abs(difference).max() < 1e-7
    assert spec.in_box(back).all()


@pytest.mark.parametrize("name", list(LIMBS))
def test_coordinates_at_the_degenerate_poses(name):
    """docs/urdf.md: a straight (or folded) elbow/knee sets q3 = 0, unless a leg's foot fixes the twist; the
    upper segment along the forward axis sets q3 = 0; the directions are kept either way."""
    spec = LIMBS[name]
    poses = np.zeros((4, spec.n_dof))
    poses[:, 2] = 0.7 * spec.lower[2]  # a twist that the degenerate poses lose
    poses[1, 3] = np.pi  # folded
    poses[2, 1] = 3 * np.pi / 2  # upper segment forward: the Euler singularity, elbow straight
    poses[3, 1], poses[3, 3] = np.pi / 2, 1.0  # upper segment backward, bent
    directions = fk_directions(spec, poses)
    back = coordinates(spec, directions)
    np.testing.assert_allclose(fk_directions(spec, back), directions, atol=1e-12)
    assert spec.in_box(back).all()
    if spec.kind == "arm":
        np.testing.assert_allclose(back[:, 2], 0.0, atol=1e-12)
    else:  # the foot turns the straight leg: no eversion, the hip rotation where it was
        np.testing.assert_allclose(back[:2, 2], poses[:2, 2], atol=1e-12)
        np.testing.assert_allclose(back[:2, 5], 0.0, atol=1e-12)
        np.testing.assert_allclose(back[2:, 2], 0.0, atol=1e-12)
        held = coordinates(spec, directions[:, :2])  # no foot: the straight leg's twist is 0, the ankle held
        np.testing.assert_allclose(held[:3, 2], 0.0, atol=1e-12)
        np.testing.assert_allclose(held[:, 4:], 0.0)
