"""The simulator step's compiled kernels called directly: the integration that ends a step, and the network's
evaluation at one pose. Real numba kernels and shipped networks; the whole step is test_sim's."""

from __future__ import annotations

import numpy as np
import pytest

from human_limits_ros.limbs import LIMBS
from human_limits_ros.sim_step import ANCHOR_VALUE, DIVERGED_SPEED, end_step, evaluate_at


def test_end_step_integrates_semi_implicitly_and_reports_the_state_in_project_coordinates():
    """q+ = q + dt v+ in DART's coordinates; the project's are DART's times the signs, the full circles wrapped into
    [0, 2 pi); a state with a NaN or a speed beyond DIVERGED_SPEED is not sane."""
    periodic = LIMBS["left_arm"].periodic
    signs = np.array([1.0, -1.0, 1.0, 1.0])  # the left shoulder's Euler joint holds -q2
    q, v_next, dt = np.array([6.2, 0.1, 0.3, 1.0]), np.array([2.0, 3.0, -1.0, 0.5]), 0.1
    q_out, v_out, positions, velocities = (np.empty(4) for _ in range(4))
    assert end_step(q, v_next, dt, signs, periodic, q_out, v_out, positions, velocities)
    np.testing.assert_allclose(q_out, [6.4, 0.4, 0.2, 1.05], rtol=0, atol=1e-15)
    np.testing.assert_array_equal(v_out, v_next)
    np.testing.assert_allclose(positions, [6.4 - 2 * np.pi, 2 * np.pi - 0.4, 0.2, 1.05], rtol=0, atol=1e-14)
    np.testing.assert_array_equal(velocities, [2.0, -3.0, -1.0, 0.5])
    for bad in ([0.0, 0.0, 0.0, 2.0 * DIVERGED_SPEED], [0.0, np.nan, 0.0, 0.0]):
        assert not end_step(q, np.array(bad), dt, signs, periodic, q_out, v_out, positions, velocities), bad


@pytest.mark.parametrize("limb", ["left_arm", "right_leg"])
def test_evaluate_at_is_the_models_c_and_makes_the_pose_the_bounds_base(models, limb, rng):
    model = models(limb)
    poses = model.spec.sample_box(20, rng)
    values, gradients = model.evaluate(poses)
    for pose, value, gradient in zip(poses, values, gradients, strict=True):
        found, anchor, scalars = np.empty(model.spec.n_dof), np.empty(model.spec.n_dof), np.zeros(4)
        assert evaluate_at(pose, model.network, found, anchor, scalars) == pytest.approx(value, abs=1e-6)
        np.testing.assert_allclose(found, gradient, atol=1e-5)  # float32 layers, here as compiled loops
        np.testing.assert_array_equal(anchor, pose)
        assert scalars[ANCHOR_VALUE] == pytest.approx(value, abs=1e-6)
