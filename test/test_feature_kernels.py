"""The feature map's compiled kernels called directly on a layout FeatureMap builds: the angle and direction
blocks against their definitions and the library's kinematics, and the pullback as dC/dF times the exact
Jacobian. Real numba kernels; the feature sets through FeatureMap are test_features'."""

from __future__ import annotations

import numpy as np
import pytest

from human_limits_ros.feature_kernels import feature_kernel, pullback_kernel
from human_limits_ros.features import FeatureMap
from human_limits_ros.kinematics import forward_kinematics
from human_limits_ros.limbs import LIMBS

UNIT_LENGTHS = {"arm": (1.0, 1.0), "leg": (1.0, 1.0, 1.0)}  # the kernels' directions are unit segments


@pytest.mark.parametrize("limb", ["left_arm", "left_leg"])  # left: canonical coordinates are the limb's own
def test_the_kernel_computes_cosines_of_the_angles_then_the_segment_directions(limb, rng):
    spec = LIMBS[limb]
    features = FeatureMap(spec, "angles+directions")
    q = spec.sample_box(200, rng)
    values, stored = feature_kernel(q, features.layout, False)
    angles = len(features.dofs)
    np.testing.assert_allclose(values[:, :angles], np.cos(q[:, features.dofs] - features.phases), rtol=0, atol=1e-15)
    points = forward_kinematics(spec, q, lengths=UNIT_LENGTHS[spec.kind])[0]
    np.testing.assert_allclose(values[:, angles:], np.diff(points, axis=1).reshape(len(q), -1), rtol=0, atol=1e-12)
    assert all(len(kept) == 0 for kept in stored)  # nothing kept for a pullback that was not asked for
    again, _ = feature_kernel(q, features.layout, True)
    np.testing.assert_array_equal(again, values)


@pytest.mark.parametrize("limb", ["left_arm", "left_leg"])
def test_the_pullback_kernel_is_df_times_the_exact_jacobian(limb, rng):
    """dC/dq = dC/dF J(q): J of an angle feature -sin(q - phase) at its DOF, of the directions the difference of
    consecutive points' kinematic Jacobians."""
    spec = LIMBS[limb]
    features = FeatureMap(spec, "angles+directions")
    q = spec.sample_box(200, rng)
    values, stored = feature_kernel(q, features.layout, True)
    jacobian = np.zeros((len(q), values.shape[1], spec.n_dof))
    for column, (dof, phase) in enumerate(zip(features.dofs, features.phases, strict=True)):
        jacobian[:, column, dof] = -np.sin(q[:, dof] - phase)
    point_jacobian = forward_kinematics(spec, q, lengths=UNIT_LENGTHS[spec.kind], jacobian=True)[1]
    jacobian[:, len(features.dofs) :] = np.diff(point_jacobian, axis=1).reshape(len(q), -1, spec.n_dof)
    grad = rng.normal(size=values.shape)
    expected = np.einsum("nk,nkd->nd", grad, jacobian)
    np.testing.assert_allclose(pullback_kernel(grad, features.layout, stored), expected, rtol=0, atol=1e-12)
