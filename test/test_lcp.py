"""The simulator's LCP (lcp.py) against its definition: impulses >= 0 complementary to the rows' slacks >= 0,
and v+ = v_free + W G^T lam with W the inverse of the augmented mass matrix; these are the optimality conditions
of the convex QP whose answer is the velocity nearest the free motion's (in the mass metric) that meets every
row, so they pin it down. Problems are built as the simulator builds them (docs/simulator.md): a learned row or
two with any gradient (at times parallel to a box row, where the constraint force mixing keeps the active set
regular), and box rows in pairs for the bounded DOFs, whose targets come from a pose inside the box; hypothesis
draws them."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from human_limits_ros.lcp import solve_rows

EXAMPLES = settings(max_examples=150, deadline=None, database=None, derandomize=True)
DT = 0.001


def augmented(mass: np.ndarray, implicit: np.ndarray, dt: float) -> np.ndarray:
    """M + dt D + dt^2 K: what the LCP's W inverts (DART's getAugMassMatrix)."""
    return mass + np.diag(dt * implicit[0] + dt * dt * implicit[1])


@st.composite
def step_problems(draw):
    """(rows, targets, v_free, mass, implicit): one step's LCP as LimbSimulator builds it, always feasible."""
    n = draw(st.sampled_from([4, 6]))  # an arm or a leg
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    root = rng.normal(size=(n, n))
    mass = root @ root.T + 0.05 * np.eye(n)  # symmetric positive definite, as a limb's mass matrix
    implicit = np.stack([rng.uniform(0.0, 1.0, n), rng.uniform(0.0, 200.0, n) * (rng.random(n) < 0.3)])
    bounded = np.arange(2, n)  # the first two DOFs are full circles, as the shoulder's and the hip's
    # A pose in its box, some DOFs on a face; the box rows' velocity targets (lower - q) / dt, (q - upper) / dt.
    lower, upper = -rng.uniform(0.1, 2.0, n), rng.uniform(0.1, 2.0, n)
    q = rng.uniform(lower, upper)
    faces = rng.random(n) < 0.4
    q = np.where(faces, np.where(rng.random(n) < 0.5, lower, upper), q)
    learned = draw(st.integers(1, 2))  # a step's learned row, and with a relinearisation a second one
    rows = np.zeros((learned + 2 * len(bounded), n))
    targets = np.zeros(len(rows))
    # The learned rows are met by some velocity inside the box's velocity bounds: they ask C up by at most
    # what that velocity gives, so the problem is feasible, as the simulator's is.
    reachable = rng.uniform((lower - q) / DT, (upper - q) / DT)
    for r in range(learned):
        rows[r] = rng.normal(size=n) * rng.choice([1e-3, 1.0], size=n, p=[0.2, 0.8])
        if draw(st.booleans()):  # C's gradient along one bounded DOF alone, as a box row's
            rows[r] = np.eye(n)[rng.choice(bounded)] * rng.choice([-1.0, 1.0]) * rng.uniform(0.01, 2.0)
        targets[r] = rows[r] @ reachable - rng.uniform(0.0, 1.0)
    for k, dof in enumerate(bounded):
        rows[learned + 2 * k, dof], rows[learned + 2 * k + 1, dof] = 1.0, -1.0
        targets[learned + 2 * k], targets[learned + 2 * k + 1] = (lower[dof] - q[dof]) / DT, (q[dof] - upper[dof]) / DT
    v_free = reachable + rng.normal(scale=draw(st.sampled_from([0.1, 10.0, 1e3])), size=n)
    return rows, targets, v_free, mass, implicit


def solved(rows, targets, v_free, mass, implicit):
    impulses, force, v_plus = np.zeros(len(rows)), np.zeros(len(v_free)), np.zeros(len(v_free))
    slack = solve_rows(rows, targets, v_free, mass, implicit, DT, impulses, force, v_plus)
    return impulses, force, v_plus, slack


@given(step_problems())
@EXAMPLES
def test_the_answer_meets_every_row_with_complementary_impulses(problem):
    rows, targets, v_free, mass, implicit = problem
    impulses, force, v_plus, slack = solved(*problem)
    metric = augmented(mass, implicit, DT)
    scale = 1.0 + np.abs(targets).max() + np.abs(rows @ v_free).max()
    slacks = rows @ v_plus - targets
    assert np.all(impulses >= 0.0)
    assert slacks.min() >= -1e-6 * scale, slacks
    assert np.abs(impulses * slacks).max() <= 1e-6 * scale * (1.0 + impulses.max())
    # v+ = v_free + W G^T lam and the force G^T lam / dt, with W the augmented mass matrix's inverse
    np.testing.assert_allclose(v_plus, v_free + np.linalg.solve(metric, rows.T @ impulses), rtol=1e-6,
                               atol=1e-9 * scale)  # fmt: skip
    np.testing.assert_allclose(force, rows.T @ impulses / DT, rtol=1e-9, atol=1e-9)
    assert slack == pytest.approx(slacks[0], rel=1e-9, abs=1e-9 * scale)


@given(step_problems())
@EXAMPLES
def test_a_free_motion_that_meets_every_row_is_left_alone(problem):
    rows, targets, v_free, mass, implicit = problem
    targets = np.minimum(targets, rows @ v_free - 1e-3)  # every row already met
    impulses, force, v_plus, _ = solved(rows, targets, v_free, mass, implicit)
    assert np.all(impulses == 0.0)
    np.testing.assert_array_equal(v_plus, v_free)
    np.testing.assert_array_equal(force, 0.0)
