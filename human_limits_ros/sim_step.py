"""The simulator's step around DART's, compiled as two calls: a plan (the free motion, the gradient bound's
skip, the network where the free motion ends, the LCP's rows) and ``solve_step`` (the LCP), with a third,
``relinearise_step``, where the impulse moves the step's end far, then ``end_step``, the integration that
ends it. Each numba call from Python costs a dispatch for every array it is handed, as much as the
arithmetic of most of these kernels, so a step makes two or three calls, the simulator's arrays are packed
into a few (``limb_rows``, ``step_work``), and only the calls that evaluate the network are handed it
(docs/simulator.md).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .lcp import Box, box_violated, build_rows, solve_rows
from .one_pose import one_pose_value

# The learned row aims a hair beyond the margin: a limb pressed against the limit rests at C = margin + this
# instead of straddling the margin by round-off.
TARGET_CLEARANCE = np.radians(0.05)
# Error reduction once the margin is violated: each step asks back ERROR_REDUCTION of the violation, at most
# MAX_ERROR_REDUCTION_VELOCITY dt, so that a pose started deep in the invalid set is pushed back without a
# kick (radians of C per second; from C = -30 degrees, at the margin again within half a second).
ERROR_REDUCTION = 0.2
MAX_ERROR_REDUCTION_VELOCITY = 1.0
# A step whose free motion ends, by the gradient bound, at least this far beyond the margin cannot meet the
# learned limit: it runs with the box rows alone and evaluates no network (docs/simulator.md).
SKIP_CLEARANCE = np.radians(0.5)
# An impulse that moves the step's end this far from where the row was linearised (at tens of rad/s) leaves
# C's curvature over the move unresolved. The step is then split into ceil(move / RELINEARISATION_MOVE)
# steps of a fraction of its dt, at most MAX_SPLIT, each with its own free motion, evaluation and LCP; a
# piece that still moves this far is linearised again halfway along its move and solved once more, with
# both linearisations as rows. One linearisation left up to a degree (at twice the exploration torques, 46
# rad/s: -0.9 degrees; relinearised at the impulse's end -1.5 on a leg at 80 rad/s, halfway -0.36), and the
# halfway row alone, past a ridge of C where its gradient turns, up to -1.05; both rows without the split,
# near the shoulder's Euler singularity where a push drives the arm to 40-125 rad/s and the impulse moves
# the end by degrees, left steps 1-2 degrees below the margin (docs/simulator.md).
RELINEARISATION_MOVE = np.radians(0.25)
MAX_SPLIT = 32
DIVERGED_SPEED = 1e3  # rad/s: beyond this the state is no longer physical

# What plan_step leaves to solve.
NO_ROWS = 0  # no row is violated: DART's step alone
BOX_ROWS = 1  # the box rows alone (the learned limit off, or out of reach this step)
LEARNED_ROWS = 2  # the learned row and the box rows
# Slots of the step's scalars and counters (LimbSimulator's arrays, written by the kernels).
ANCHOR_VALUE, GOAL = 0, 1  # C where the network was last evaluated; the learned row's goal this step
EVALUATIONS, VIOLATIONS, ACTIVATIONS = 0, 1, 2
# Rows of the step's work array (step_work): n-vectors (the free and the constrained velocities, the free
# motion's end, the last evaluation's gradient and pose), then the LCP's rows, their targets and impulses.
V_FREE, V_PLUS, END_POSE, GRADIENT, ANCHOR, FIRST_ROW = range(6)
# Rows of the integrated state (end_step's output): DART's q and v, then the project's positions and velocities.
STATE_ROWS = 4


def limb_rows(signs: np.ndarray, periodic: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """(4, n) float rows of a limb's constants as the kernels read them (lcp.Box): DART's signs, 1.0 where a
    DOF is bounded by the box (not a full circle), the box in DART's coordinates."""
    lower, upper = np.sort([signs * lower, signs * upper], axis=0)
    return np.stack([signs, (~np.asarray(periodic, dtype=bool)).astype(float), lower, upper])


def step_work(limb: np.ndarray) -> np.ndarray:
    """The zeroed work array of a limb (``limb_rows``): its n-vectors, then the LCP's rows (room for a second
    linearisation of the learned row, the learned row, two box rows per bounded DOF, whose G is fixed here),
    their targets and impulses; as wide as the wider of n and the rows' count."""
    bounded = np.flatnonzero(limb[1])
    n, count = limb.shape[1], 2 + 2 * len(bounded)
    work = np.zeros((FIRST_ROW + count + 2, max(n, count)))
    for k, dof in enumerate(bounded):
        work[FIRST_ROW + 2 + 2 * k, dof], work[FIRST_ROW + 3 + 2 * k, dof] = 1.0, -1.0
    return work


@njit(cache=True, nogil=True, inline="always")
def _views(work, n):  # pragma: no cover - compiled
    """The work array's parts: v_free, v_plus, end_pose, gradient, anchor (n,), rows (count, n), targets and
    impulses (count,)."""
    count = work.shape[0] - FIRST_ROW - 2
    return (work[V_FREE, :n], work[V_PLUS, :n], work[END_POSE, :n], work[GRADIENT, :n], work[ANCHOR, :n],
            work[FIRST_ROW : FIRST_ROW + count, :n], work[FIRST_ROW + count, :count],
            work[FIRST_ROW + count + 1, :count])  # fmt: skip


@njit(cache=True, nogil=True, inline="always")
def _box(limb):  # pragma: no cover - compiled
    return Box(limb[0], limb[1], limb[2], limb[3])


@njit(cache=True, nogil=True)
def _free_motion(v, acceleration, positions, signs, dt, v_free, end_pose):  # pragma: no cover - compiled
    """v_free = v + dt a (DART coordinates) and the pose it ends at, q_f = q + dt v_free (project's)."""
    for j in range(v.shape[0]):
        v_free[j] = v[j] + dt * acceleration[j]
        end_pose[j] = positions[j] + dt * signs[j] * v_free[j]


@njit(cache=True, nogil=True)
def _distance_bound(value, anchor, pose, bounded, lipschitz):  # pragma: no cover - compiled
    """The least C can be at ``pose`` given C = value at ``anchor`` and |dC/dq| <= lipschitz (full circles,
    the DOFs not ``bounded``, on the circle)."""
    total = 0.0
    for j in range(pose.shape[0]):
        difference = pose[j] - anchor[j]
        if bounded[j] == 0.0:
            difference = (difference + np.pi) % (2.0 * np.pi) - np.pi
        total += difference * difference
    return value - lipschitz * np.sqrt(total)


@njit(cache=True, nogil=True)
def _row_goal(value_free, gradient, end_pose, positions, margin, dt):  # pragma: no cover - compiled
    """The learned row's goal, and whether the step begins below the margin: C where it begins is C(q_f)
    carried back along the free motion to first order; below the margin the goal is an error-reduction step."""
    value_now = value_free
    for j in range(end_pose.shape[0]):
        value_now -= gradient[j] * (end_pose[j] - positions[j])
    goal = margin + TARGET_CLEARANCE
    if value_now >= margin:
        return goal, False
    return value_now + min(ERROR_REDUCTION * (goal - value_now), MAX_ERROR_REDUCTION_VELOCITY * dt), True


@njit(cache=True, nogil=True)
def _largest_change(after, before):  # pragma: no cover - compiled
    """max |after - before| over the DOFs."""
    change = 0.0
    for j in range(after.shape[0]):
        change = max(change, abs(after[j] - before[j]))
    return change


@njit(cache=True, nogil=True)
def evaluate_at(pose, network, gradient, anchor, scalars):  # pragma: no cover - compiled
    """C at one pose (project coordinates); dC/dq lands in ``gradient``, and the pose becomes the gradient
    bound's base (``anchor``, scalars[ANCHOR_VALUE])."""
    value, pose_gradient = one_pose_value(pose, network)
    gradient[:] = pose_gradient
    anchor[:] = pose
    scalars[ANCHOR_VALUE] = value
    return value


@njit(cache=True, nogil=True)
def _box_rows_left(q, box, v_free, dt, targets):  # pragma: no cover - compiled
    """The box rows' targets; BOX_ROWS if the free motion violates one, else NO_ROWS."""
    return BOX_ROWS if box_violated(q, box, v_free, dt, targets[2:]) else NO_ROWS


@njit(cache=True, nogil=True)
def plan_box_step(q, v, acceleration, positions, dt, limb, work):  # pragma: no cover - compiled
    """The step up to its LCP with the learned limit off: the free motion and the box rows. Returns what is
    left to solve, NO_ROWS or BOX_ROWS; ``limb`` and ``work`` are LimbSimulator's (limb_rows, step_work)."""
    box = _box(limb)
    v_free, _, end_pose, _, _, _, targets, _ = _views(work, q.shape[0])
    _free_motion(v, acceleration, positions, box.signs, dt, v_free, end_pose)
    return _box_rows_left(q, box, v_free, dt, targets)


@njit(cache=True, nogil=True)
def plan_step(q, v, acceleration, positions, dt, margin, lipschitz, network, limb, work, scalars,
              counts):  # fmt: skip  # pragma: no cover - compiled
    """The step up to its LCP with the learned limit on: the free motion, and unless the gradient bound
    ``lipschitz`` (inf: none) from the last evaluation puts the limit out of reach, C and its row where the
    free motion ends. Returns what is left to solve: NO_ROWS, BOX_ROWS or LEARNED_ROWS."""
    box = _box(limb)
    v_free, _, end_pose, gradient, anchor, rows, targets, _ = _views(work, q.shape[0])
    _free_motion(v, acceleration, positions, box.signs, dt, v_free, end_pose)
    if lipschitz < np.inf:
        bound = _distance_bound(scalars[ANCHOR_VALUE], anchor, end_pose, box.bounded, lipschitz)
        if bound >= margin + SKIP_CLEARANCE:
            return _box_rows_left(q, box, v_free, dt, targets)
    value_free = evaluate_at(end_pose, network, gradient, anchor, scalars)
    counts[EVALUATIONS] += 1
    goal, below = _row_goal(value_free, gradient, end_pose, positions, margin, dt)
    scalars[GOAL] = goal
    counts[VIOLATIONS] += below
    if build_rows(q, goal, value_free, gradient, v_free, v_free, dt, box, rows[1:], targets[1:]):
        return LEARNED_ROWS
    return NO_ROWS


@njit(cache=True, nogil=True)
def solve_step(left, mass, implicit, dt, work, counts, force):  # pragma: no cover - compiled
    """The LCP the plan left (BOX_ROWS or LEARNED_ROWS); writes the constraint force G^T lam / dt. Returns how
    far (radians, largest DOF) the impulse moves the step's end if that is more than RELINEARISATION_MOVE,
    else 0: then the step is split (sim.py), or within a split ``relinearise_step`` solves it again (the
    rows hold room for a second linearisation, then the learned row, then the box rows)."""
    v_free, v_plus, _, _, _, rows, targets, impulses = _views(work, force.shape[0])
    if left == BOX_ROWS:
        solve_rows(rows[2:], targets[2:], v_free, mass, implicit, dt, impulses[2:], force, v_plus)
        return 0.0
    solve_rows(rows[1:], targets[1:], v_free, mass, implicit, dt, impulses[1:], force, v_plus)
    move = dt * _largest_change(v_plus, v_free)
    if move > RELINEARISATION_MOVE:
        return move
    counts[ACTIVATIONS] += impulses[1] > 0.0
    return 0.0


@njit(cache=True, nogil=True)
def relinearise_step(q, positions, mass, implicit, dt, network, limb, work, scalars, counts,
                     force):  # fmt: skip  # pragma: no cover - compiled
    """C evaluated halfway along the impulse's move, and the LCP solved again with both linearisations as
    rows (docs/simulator.md); overwrites the constraint force."""
    box = _box(limb)
    v_free, v_plus, _, gradient, anchor, rows, targets, impulses = _views(work, q.shape[0])
    v_at = 0.5 * (v_free + v_plus)
    value_at = evaluate_at(positions + dt * box.signs * v_at, network, gradient, anchor, scalars)
    counts[EVALUATIONS] += 1
    rows[0], targets[0] = rows[1], targets[1]  # the first linearisation stays a row
    build_rows(q, scalars[GOAL], value_at, gradient, v_at, v_free, dt, box, rows[1:], targets[1:])
    solve_rows(rows, targets, v_free, mass, implicit, dt, impulses, force, v_plus)
    counts[ACTIVATIONS] += impulses[0] + impulses[1] > 0.0


@njit(cache=True, nogil=True)
def to_project(q, v, limb, positions, velocities):  # pragma: no cover - compiled
    """DART state to project coordinates (full circles wrapped into [0, 2 pi)); False if not sane."""
    box = _box(limb)
    sane = True
    for j in range(q.shape[0]):
        sane &= np.isfinite(q[j]) and np.isfinite(v[j]) and abs(v[j]) < DIVERGED_SPEED
        positions[j] = box.signs[j] * q[j]
        if box.bounded[j] == 0.0:
            positions[j] %= 2.0 * np.pi
        velocities[j] = box.signs[j] * v[j]
    return sane


@njit(cache=True, nogil=True)
def end_step(q, work, constrained, dt, limb, state):  # pragma: no cover - compiled
    """DART's semi-implicit integration from the step's end velocities v+ (the work array's v_free, or with
    ``constrained`` its LCP answer): q+ = q + dt v+, as ``World.step`` integrates these joints, whose positions
    are vectors. Writes ``state`` (STATE_ROWS, n): q+, v+ and the same in project coordinates. False if the
    new state is not sane."""
    v_next = work[V_PLUS if constrained else V_FREE]
    q_out, v_out = state[0], state[1]
    for j in range(q.shape[0]):
        v_out[j] = v_next[j]
        q_out[j] = q[j] + dt * v_next[j]
    return to_project(q_out, v_out, limb, state[2], state[3])


@njit(cache=True, nogil=True)
def all_finite(values):  # pragma: no cover - compiled
    return np.isfinite(values).all()
