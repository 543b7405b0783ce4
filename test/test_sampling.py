import numpy as np

from human_limits_ros.limbs import LIMBS
from human_limits_ros.sampling import balanced_poses, oracle_categories, uniform_labelled


def test_balanced_poses_hold_k_per_category_inside_the_box(oracle, rng):
    spec = LIMBS["left_leg"]
    data = balanced_poses(oracle, spec, 500, rng)
    np.testing.assert_array_equal(np.bincount(data.categories), [500] * 4)
    assert spec.in_box(data.poses).all()
    # The stored categories are the oracle's own verdicts on the stored poses.
    np.testing.assert_array_equal(oracle_categories(oracle, spec, data.poses), data.categories)
    assert data.valid.sum() == 500


def test_same_seed_same_data(oracle):
    spec = LIMBS["right_arm"]
    first = balanced_poses(oracle, spec, 200, np.random.default_rng(3))
    second = balanced_poses(oracle, spec, 200, np.random.default_rng(3))
    np.testing.assert_array_equal(first.poses, second.poses)


def test_uniform_samples_are_unbalanced(oracle, rng):
    data = uniform_labelled(oracle, LIMBS["left_arm"], 50_000, rng)
    shares = np.bincount(data.categories, minlength=3) / 50_000
    assert 0.16 < shares[0] < 0.20  # 18 % of the arm box is valid (measured; binomial sd at 50k: 0.2 points)
