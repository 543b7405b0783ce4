"""The simulator step's compiled kernels called directly: the integration that ends a step, the network's
evaluation at one pose, and the LCP's answer in a push-back. Real numba kernels, shipped networks and DART's
mass matrix; the whole step is test_sim's."""

from __future__ import annotations

import numpy as np
import pytest

from human_limits_ros.lcp import Box, box_violated
from human_limits_ros.limbs import LIMBS, get_limb
from human_limits_ros.sim import DEFAULT_DAMPING
from human_limits_ros.sim_step import (
    ANCHOR_VALUE,
    DIVERGED_SPEED,
    ENERGY_FRACTION,
    ENERGY_SLACK,
    GOAL,
    INCREMENT,
    LEARNED_ROWS,
    PUSHED_BACK,
    end_step,
    evaluate_at,
    solve_step,
)
from human_limits_ros.skeleton import BODY_MASS, build_skeleton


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


@pytest.mark.parametrize("pushed_back", [True, False])
def test_a_push_back_through_a_nearly_flat_gradient_adds_no_energy(pushed_back):
    """The right arm below its 5-degree margin at a ridge of C, the elbow at its box bound, the twist 0.6 degrees
    from its own: what the box leaves of C's gradient lies on the shoulder, 0.004 per rad, and C at the step's
    start lies 0.0025 degrees above where the free motion's end carries it back (the state a refined right arm
    reached in test_sim's push-back test, seed 15, half a step of 1 ms). Holding C there swung the shoulder to 18
    rad/s and added 77 J in one solve; in a push-back the held answer keeps to the energy allowance. Not pushed
    back (at or above the margin, under a push), the hold stands at whatever energy it takes."""
    spec = get_limb("right_arm")
    damping = np.array(DEFAULT_DAMPING[spec.kind], float)
    skeleton, _, _, _, signs = build_skeleton(spec, np.asarray(spec.segment_lengths, float), damping, BODY_MASS)
    q = np.array([4.16867777, -2.54985947, -1.03735064, -1.5e-10])  # DART's coordinates
    skeleton.setPositions(q)
    mass, implicit, dt = skeleton.getMassMatrix(), np.stack([damping, np.zeros(4)]), 5e-4
    bounded = np.flatnonzero(~spec.periodic)
    box = Box(signs, bounded, *np.sort([signs * spec.lower, signs * spec.upper], axis=0))
    rows = np.zeros((2 + 2 * len(bounded), 4))
    for k, dof in enumerate(bounded):
        rows[2 + 2 * k, dof], rows[3 + 2 * k, dof] = 1.0, -1.0
    rows[1] = [-5.07e-05, 4.384e-03, -1.766e-05, -2.04028e-01]  # dC/dq where the free motion ends, times the signs
    v_free = np.array([0.11716109, -2.21521714, -3.90299421, -0.01027465])
    increment = np.radians(0.0286) if pushed_back else 0.0
    targets = np.zeros(len(rows))
    targets[1] = rows[1] @ v_free + np.radians(0.0025) / dt + increment / dt  # held 0.0025 degrees up, then pushed
    assert box_violated(q, box, v_free, dt, targets[2:])  # the elbow at its bound
    scalars = np.array([np.radians(4.144), np.radians(4.147) + increment, increment, float(pushed_back)])
    work = (v_free, np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(4), rows, targets, np.zeros(len(rows)))
    force = np.zeros(4)
    solve_step(LEARNED_ROWS, mass, implicit, dt, work, scalars, np.zeros(3, dtype=np.int64), force)
    v_plus = work[1]
    energy, free_energy = 0.5 * v_plus @ mass @ v_plus, 0.5 * v_free @ mass @ v_free
    if pushed_back:
        assert energy <= (1.0 + ENERGY_FRACTION) * free_energy + ENERGY_SLACK + 1e-9
        assert np.abs(v_plus).max() < 5.0
        assert scalars[GOAL] < np.radians(4.147)  # lowered to what the answer asks, for a relinearisation
    else:
        # C held through the flat gradient (to the compliance on the LCP diagonal: the row is nearly the elbow's)
        assert rows[1] @ v_plus == pytest.approx(targets[1], rel=1e-3)
        assert energy > 10.0 * free_energy and np.abs(v_plus).max() > 10.0
    assert scalars[INCREMENT] == increment and scalars[PUSHED_BACK] == pushed_back
