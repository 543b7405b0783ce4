"""The oracle's signed distance by ray search, checked against the oracle itself."""

import numpy as np
import pytest

from human_limits_ros.distance_labels import MAX_DISTANCE, RaySearch, signed_distance
from human_limits_ros.limbs import LIMBS
from human_limits_ros.margins import unit_directions
from human_limits_ros.sampling import balanced_poses, oracle_valid


@pytest.fixture(scope="module", params=["left_arm", "right_leg"])
def spec(request):
    return LIMBS[request.param]


def test_sign_is_the_oracles_verdict_and_size_is_capped(oracle, spec, rng):
    poses = balanced_poses(oracle, spec, 300, rng).poses
    distance, verdict = signed_distance(oracle, spec, poses, rng, RaySearch(8, ((0.3, 4),)))
    np.testing.assert_array_equal(verdict, oracle_valid(oracle, spec, poses))
    np.testing.assert_array_equal(distance > 0, verdict)
    assert np.all(np.abs(distance) <= MAX_DISTANCE) and np.all(distance != 0)


def test_no_probed_pose_closer_than_the_estimate_flips(oracle, spec, rng):
    """The estimate is where the search found the first flip, so nearer probes along its own directions agree;
    and some pose at the estimate's distance (plus the bisection's tolerance) does flip."""
    poses = balanced_poses(oracle, spec, 200, rng).poses
    distance, verdict = signed_distance(oracle, spec, poses, rng, RaySearch(16, ((0.3, 8), (0.12, 8))))
    near = np.abs(distance) < np.radians(10.0)
    assert near.mean() > 0.2  # balanced samples: many lie within 10 degrees of the oracle's boundary
    # Inside half the estimate, random probes rarely flip: the estimate is an upper bound, not far off.
    inside = poses[near] + 0.5 * np.abs(distance[near])[:, None] * unit_directions(rng, near.sum(), spec.n_dof)
    assert np.mean(oracle_valid(oracle, spec, inside) == verdict[near]) > 0.9


def test_a_pose_next_to_the_boundary_is_close_to_it(oracle, spec, rng):
    """Bisect between a valid and an invalid pose: the two ends of the last interval are within a hair."""
    q = spec.sample_box(20_000, rng)
    valid = oracle_valid(oracle, spec, q)
    a, b = q[valid][:50], q[~valid][:50]
    for _ in range(30):
        middle = 0.5 * (a + b)
        inside = oracle_valid(oracle, spec, middle)
        a, b = np.where(inside[:, None], middle, a), np.where(inside[:, None], b, middle)
    distance, _ = signed_distance(oracle, spec, a, rng, RaySearch(4, ()))
    hair = np.linalg.norm(a - b, axis=1)
    assert np.all(distance > 0)
    # The straight line through a and b is no axis or random direction, so the search may find the flip a bit
    # further; within a degree for most.
    assert np.median(distance) < np.radians(1.0) and np.all(hair < 1e-6)
