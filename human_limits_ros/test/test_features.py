import numpy as np
import pytest

from human_limits_ros.features import FEATURE_SETS, compute_features, feature_count
from human_limits_ros.limbs import LIMBS


@pytest.mark.parametrize("name", list(LIMBS))
@pytest.mark.parametrize("feature_set", FEATURE_SETS)
def test_feature_jacobian_matches_finite_differences(name, feature_set, rng):
    spec = LIMBS[name]
    q = rng.uniform(spec.lower, spec.upper, (100, spec.n_dof))
    values, jac = compute_features(spec, q, feature_set, jacobian=True)
    assert values.shape == (100, feature_count(spec, feature_set)) and jac.shape == (*values.shape, spec.n_dof)
    step = 1e-6
    for dof in range(spec.n_dof):
        delta = np.zeros(spec.n_dof)
        delta[dof] = step
        numeric = compute_features(spec, q + delta, feature_set)[0] - compute_features(spec, q - delta, feature_set)[0]
        np.testing.assert_allclose(jac[..., dof], numeric / (2 * step), atol=1e-8)


def test_paper_angle_encoding_of_the_arm(rng):
    spec = LIMBS["left_arm"]
    q = rng.uniform(spec.lower, spec.upper, (50, 4))
    expected = np.stack(
        [
            np.cos(q[:, 0]),
            np.sin(q[:, 0]),
            np.cos(q[:, 1]),
            np.sin(q[:, 1]),
            np.cos(q[:, 2] + 2 * np.pi / 3),
            np.cos(q[:, 3]),
        ],
        axis=1,
    )
    np.testing.assert_allclose(compute_features(spec, q, "angles")[0], expected, atol=1e-12)


@pytest.mark.parametrize("kind", ["arm", "leg"])
def test_right_limb_features_are_its_mirror_images(kind, rng):
    left, right = LIMBS[f"left_{kind}"], LIMBS[f"right_{kind}"]
    q = rng.uniform(right.lower, right.upper, (50, right.n_dof))
    np.testing.assert_allclose(
        compute_features(right, q, "angles+directions")[0],
        compute_features(left, right.to_canonical(q), "angles+directions")[0],
    )


def test_bounded_angle_features_are_one_to_one_on_the_box():
    spec = LIMBS["left_leg"]
    for dof in np.flatnonzero(~spec.periodic):
        q = np.tile(spec.lower, (1000, 1))
        q[:, dof] = np.linspace(spec.lower[dof], spec.upper[dof], 1000)
        column = compute_features(spec, q, "angles")[0][:, 4 + list(np.flatnonzero(~spec.periodic)).index(dof)]
        assert np.all(np.diff(column) < 0)


def test_unknown_feature_set_is_refused():
    with pytest.raises(ValueError, match="unknown feature set"):
        compute_features(LIMBS["left_arm"], np.zeros((1, 4)), "quaternions")
