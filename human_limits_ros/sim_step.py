"""The simulator's step around DART's, compiled as two calls: a plan (the free motion, the gradient bound's
skip, the network where the free motion ends, the LCP's rows) and ``solve_step`` (the LCP), with a third,
``relinearise_step``, where the impulse moves the step's end far, then ``end_step``, the integration that
ends it. Each numba call from Python costs
1-4 us of dispatch, as much as the arithmetic of most of these kernels, so a step makes two where it
made up to eight, and only the calls that evaluate the network are handed it (docs/simulator.md).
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
# kick (radians of C per second; from C = -30 degrees, at the margin again within half a second where the
# increment's cap below does not slow it).
ERROR_REDUCTION = 0.2
MAX_ERROR_REDUCTION_VELOCITY = 1.0
# What the learned row asks beyond holding C where the step begins (its increment: the error reduction
# below the margin, the rest of the way to the margin's clearance above it) is scaled down where it would
# change a DOF by more than MAX_INCREMENT_CHANGE (rad/s) in a step, or, more than PUSH_BACK_DEPTH below the
# margin, speed one past MAX_PUSH_SPEED or past its speed before the step, whichever is more. With a DOF at
# its box bound, or near a peak of C below the margin, the rest of C's gradient can be hundredths of a radian
# per radian, and the increment swung the light foot at tens to hundreds of rad/s, until the state diverged.
# The depth leaves a limb pressed against the limit at speed, whose steps dip shallowly, as it was: with the
# speed bound there too, random torques took the legs 0.35 degrees below the margin, not 0.12
# (docs/simulator.md).
MAX_INCREMENT_CHANGE = 10.0
MAX_PUSH_SPEED = 2.0
PUSH_BACK_DEPTH = np.radians(0.25)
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
# A constraint answer may end with at most this fraction more kinetic energy than the free motion (and the
# answer it is measured against), plus this many joules: the increment over the answer that holds C, in a
# push-back that answer over the free motion, and a relinearised step's second answer over its first, which
# only adds a cutting plane. At a DOF that carries almost none of C's gradient (the shoulder's twist about a
# straight arm: 0.005-0.02 per rad, almost no inertia), the halfway row asked for C through it and added up
# to 2,500 J in one solve, the increment, bounded in speed but not in energy, up to 277 J on a DOF already
# spinning, and the held answer of a push-back up to 77 J; under 100 N m pushes the second answer never
# added more than 0.19 J, 1 %, while held answers there must add up to tens of joules (docs/simulator.md).
ENERGY_FRACTION = 0.05
ENERGY_SLACK = 0.05
DIVERGED_SPEED = 1e3  # rad/s: beyond this the state is no longer physical

# What plan_step leaves to solve.
NO_ROWS = 0  # no row is violated: DART's step alone
BOX_ROWS = 1  # the box rows alone (the learned limit off, or out of reach this step)
LEARNED_ROWS = 2  # the learned row and the box rows
# Slots of the step's scalars and counters (LimbSimulator's arrays, written by the kernels).
# C where the network was last evaluated; the learned row's goal this step, and its increment over C where
# the step begins (0 from the margin plus its clearance on); 1.0 if the step begins PUSH_BACK_DEPTH or more
# below the margin.
ANCHOR_VALUE, GOAL, INCREMENT, PUSHED_BACK = 0, 1, 2, 3
EVALUATIONS, VIOLATIONS, ACTIVATIONS = 0, 1, 2


@njit(cache=True, nogil=True)
def _free_motion(v, acceleration, positions, signs, dt, v_free, end_pose):  # pragma: no cover - compiled
    """v_free = v + dt a (DART coordinates) and the pose it ends at, q_f = q + dt v_free (project's)."""
    for j in range(v.shape[0]):
        v_free[j] = v[j] + dt * acceleration[j]
        end_pose[j] = positions[j] + dt * signs[j] * v_free[j]


@njit(cache=True, nogil=True)
def _difference(pose, base, periodic, j):  # pragma: no cover - compiled
    """pose[j] - base[j], on the circle (within [-pi, pi)) for a full-circle DOF."""
    difference = pose[j] - base[j]
    if periodic[j]:
        difference = (difference + np.pi) % (2.0 * np.pi) - np.pi
    return difference


@njit(cache=True, nogil=True)
def _distance(base, pose, periodic):  # pragma: no cover - compiled
    """The joint-space distance from ``base`` to ``pose`` (full circles on the circle)."""
    square = 0.0
    for j in range(pose.shape[0]):
        difference = _difference(pose, base, periodic, j)
        square += difference * difference
    return np.sqrt(square)


@njit(cache=True, nogil=True)
def _carried(value, gradient, base, pose, periodic):  # pragma: no cover - compiled
    """C at ``pose`` to first order from C = value and dC/dq = gradient at ``base``, and the distance it is
    carried over (full circles on the circle)."""
    total, square = value, 0.0
    for j in range(pose.shape[0]):
        difference = _difference(pose, base, periodic, j)
        total += gradient[j] * difference
        square += difference * difference
    return total, np.sqrt(square)


@njit(cache=True, nogil=True)
def _row_goal(value_now, margin, dt):  # pragma: no cover - compiled
    """The learned row's goal and its increment over C where the step begins (``value_now``): the margin plus
    TARGET_CLEARANCE, or below the margin that C plus an error-reduction step."""
    goal = margin + TARGET_CLEARANCE
    if value_now >= margin:
        return goal, max(goal - value_now, 0.0)
    increment = min(ERROR_REDUCTION * (goal - value_now), MAX_ERROR_REDUCTION_VELOCITY * dt)
    return value_now + increment, increment


@njit(cache=True, nogil=True)
def _largest_change(after, before):  # pragma: no cover - compiled
    """max |after - before| over the DOFs."""
    change = 0.0
    for j in range(after.shape[0]):
        change = max(change, abs(after[j] - before[j]))
    return change


@njit(cache=True, nogil=True)
def _kinetic_energy(mass, v):  # pragma: no cover - compiled
    """v^T M v / 2."""
    return 0.5 * v @ (mass @ v)


@njit(cache=True, nogil=True)
def _energy_allowance(mass, v_free, reference):  # pragma: no cover - compiled
    """The most kinetic energy a constraint answer may end with: ENERGY_FRACTION more than the free motion's
    and the reference answer's, whichever is more, plus ENERGY_SLACK."""
    energy = max(_kinetic_energy(mass, v_free), _kinetic_energy(mass, reference))
    return (1.0 + ENERGY_FRACTION) * energy + ENERGY_SLACK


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
def plan_box_step(q, v, acceleration, positions, dt, box, work):  # pragma: no cover - compiled
    """The step up to its LCP with the learned limit off: the free motion and the box rows. Returns what is
    left to solve, NO_ROWS or BOX_ROWS; ``work`` is LimbSimulator's."""
    box = Box(*box)
    v_free, _, end_pose, _, _, _, targets, _ = work
    _free_motion(v, acceleration, positions, box.signs, dt, v_free, end_pose)
    return _box_rows_left(q, box, v_free, dt, targets)


@njit(cache=True, nogil=True)
def plan_step(q, v, acceleration, positions, dt, margin, lipschitz, periodic, network, box, work, scalars,
              counts):  # fmt: skip  # pragma: no cover - compiled
    """The step up to its LCP with the learned limit on: the free motion, and unless the gradient bound
    ``lipschitz`` (inf: none) from the last evaluation puts the limit out of reach, C and its row where the
    free motion ends. Returns what is left to solve: NO_ROWS, BOX_ROWS or LEARNED_ROWS."""
    box = Box(*box)
    v_free, _, end_pose, gradient, anchor, rows, targets, _ = work
    _free_motion(v, acceleration, positions, box.signs, dt, v_free, end_pose)
    if lipschitz < np.inf:
        lowest = scalars[ANCHOR_VALUE] - lipschitz * _distance(anchor, end_pose, periodic)  # C's bound at q_f
        if lowest >= margin + SKIP_CLEARANCE:
            return _box_rows_left(q, box, v_free, dt, targets)
    # C where the step begins, to first order from the nearer of the last evaluation and the free motion's
    # end: at tens of rad/s the free motion moves degrees, and across a turn of the gradient C(q_f) carried
    # back along it put C at the start 2 degrees below what the last evaluation, there, had found.
    value_now, last_distance = _carried(scalars[ANCHOR_VALUE], gradient, anchor, positions, periodic)
    value_free = evaluate_at(end_pose, network, gradient, anchor, scalars)
    counts[EVALUATIONS] += 1
    value_back, end_distance = _carried(value_free, gradient, end_pose, positions, periodic)
    if end_distance <= last_distance:
        value_now = value_back
    scalars[GOAL], scalars[INCREMENT] = _row_goal(value_now, margin, dt)
    scalars[PUSHED_BACK] = value_now < margin - PUSH_BACK_DEPTH
    counts[VIOLATIONS] += value_now < margin
    if build_rows(q, scalars[GOAL], value_free, gradient, v_free, v_free, dt, box, rows[1:], targets[1:]):
        return LEARNED_ROWS
    return NO_ROWS


@njit(cache=True, nogil=True)
def _pushes_too_fast(v_plus, v_free, pushed_back):  # pragma: no cover - compiled
    """Whether the increment may break its speed bounds: the impulse changes some DOF by more than
    MAX_INCREMENT_CHANGE, or, in a push-back (PUSH_BACK_DEPTH or more below the margin), some DOF ends
    faster than MAX_PUSH_SPEED and than it began."""
    for j in range(v_plus.shape[0]):
        if abs(v_plus[j] - v_free[j]) > MAX_INCREMENT_CHANGE:
            return True
        if pushed_back and abs(v_plus[j]) > MAX_PUSH_SPEED and abs(v_plus[j]) > abs(v_free[j]):
            return True
    return False


@njit(cache=True, nogil=True)
def _capped_push(v_plus, v_free, mass, implicit, dt, work, scalars, force):  # pragma: no cover - compiled
    """The LCP solved again with the learned row's target lowered into the bounds: solved holding C where the
    step begins (the increment removed), then with the target raised back by the largest fraction of the way
    that keeps every DOF within the increment's speed bounds and the kinetic energy within
    ``_energy_allowance`` over the held answer, along the line between the two answers (exact while the
    active set stays). In a push-back (PUSHED_BACK), where the held answer itself would end beyond the
    allowance over the free motion and asks C up, C is held instead where the free motion's end carries it
    back to the step's start: the row's target is then 0, G v+ >= 0, which the answer meets by projecting
    v_free, adding no energy. Lowers scalars[GOAL] to match, for a relinearisation."""
    _, _, _, _, _, rows, targets, impulses = work
    pushed, pushed_target, pushed_back = v_plus.copy(), targets[1], scalars[PUSHED_BACK] > 0.0
    targets[1] -= scalars[INCREMENT] / dt
    solve_rows(rows[1:], targets[1:], v_free, mass, implicit, dt, impulses[1:], force, v_plus)
    if pushed_back and targets[1] > 0.0 and _kinetic_energy(mass, v_plus) > _energy_allowance(mass, v_free, v_free):
        targets[1] = 0.0
        solve_rows(rows[1:], targets[1:], v_free, mass, implicit, dt, impulses[1:], force, v_plus)
    lowered = pushed_target - targets[1]
    fraction = 1.0
    for j in range(v_plus.shape[0]):
        held, change = v_plus[j], pushed[j] - v_plus[j]
        if change == 0.0:
            continue
        room = MAX_INCREMENT_CHANGE  # how far the raised target may move the DOF in change's direction
        if pushed_back:
            bound = max(MAX_PUSH_SPEED, abs(v_free[j]))
            room = min(room, max(bound - held if change > 0.0 else bound + held, 0.0))
        fraction = min(fraction, room / abs(change))
    # and that keeps the kinetic energy within the allowance along the same line, where it is quadratic in the
    # fraction: KE(held) + slope fraction + curvature fraction^2
    allowance, line = _energy_allowance(mass, v_free, v_plus), pushed - v_plus
    if _kinetic_energy(mass, pushed) > allowance:
        curvature, slope = _kinetic_energy(mass, line), v_plus @ (mass @ line)
        room = allowance - _kinetic_energy(mass, v_plus)
        fraction = min(fraction, (np.sqrt(slope * slope + 4.0 * curvature * room) - slope) / (2.0 * curvature))
    targets[1] += fraction * lowered
    scalars[GOAL] -= (1.0 - fraction) * lowered * dt
    solve_rows(rows[1:], targets[1:], v_free, mass, implicit, dt, impulses[1:], force, v_plus)


@njit(cache=True, nogil=True)
def solve_step(left, mass, implicit, dt, work, scalars, counts, force):  # pragma: no cover - compiled
    """The LCP the plan left (BOX_ROWS or LEARNED_ROWS); writes the constraint force G^T lam / dt. A row's
    increment that would swing a DOF too fast or add more kinetic energy than ``_energy_allowance`` is scaled
    down (``_capped_push``). Returns how
    far (radians, largest DOF) the impulse moves the step's end if that is more than RELINEARISATION_MOVE,
    else 0: then the step is split (sim.py), or within a split ``relinearise_step`` solves it again (the
    rows' array holds room for a second linearisation, then the learned row, then the box rows)."""
    v_free, v_plus, _, _, _, rows, targets, impulses = work
    if left == BOX_ROWS:
        solve_rows(rows[2:], targets[2:], v_free, mass, implicit, dt, impulses[2:], force, v_plus)
        return 0.0
    solve_rows(rows[1:], targets[1:], v_free, mass, implicit, dt, impulses[1:], force, v_plus)
    if scalars[INCREMENT] > 0.0 and (
        _pushes_too_fast(v_plus, v_free, scalars[PUSHED_BACK] > 0.0)
        or _kinetic_energy(mass, v_plus) > _energy_allowance(mass, v_free, v_free)
    ):
        _capped_push(v_plus, v_free, mass, implicit, dt, work, scalars, force)
    move = dt * _largest_change(v_plus, v_free)
    if move > RELINEARISATION_MOVE:
        return move
    counts[ACTIVATIONS] += impulses[1] > 0.0
    return 0.0


@njit(cache=True, nogil=True)
def relinearise_step(q, positions, mass, implicit, dt, network, box, work, scalars, counts,
                     force):  # fmt: skip  # pragma: no cover - compiled
    """C evaluated halfway along the impulse's move, and the LCP solved again with both linearisations as
    rows (docs/simulator.md); overwrites the constraint force, unless the second answer would end with more
    kinetic energy than the free motion and the first answer allow (``_energy_allowance``): then the first
    answer stays."""
    box = Box(*box)
    v_free, v_plus, _, gradient, anchor, rows, targets, impulses = work
    first, first_force, first_active = v_plus.copy(), force.copy(), impulses[1] > 0.0
    v_at = 0.5 * (v_free + v_plus)
    value_at = evaluate_at(positions + dt * box.signs * v_at, network, gradient, anchor, scalars)
    counts[EVALUATIONS] += 1
    rows[0], targets[0] = rows[1], targets[1]  # the first linearisation stays a row
    build_rows(q, scalars[GOAL], value_at, gradient, v_at, v_free, dt, box, rows[1:], targets[1:])
    solve_rows(rows, targets, v_free, mass, implicit, dt, impulses, force, v_plus)
    if _kinetic_energy(mass, v_plus) > _energy_allowance(mass, v_free, first):
        v_plus[:], force[:] = first, first_force
        counts[ACTIVATIONS] += first_active
        return
    counts[ACTIVATIONS] += impulses[0] + impulses[1] > 0.0


@njit(cache=True, nogil=True)
def to_project(q, v, signs, periodic, positions, velocities):  # pragma: no cover - compiled
    """DART state to project coordinates (periodic DOFs wrapped into [0, 2 pi)); False if not sane."""
    sane = True
    for j in range(q.shape[0]):
        sane &= np.isfinite(q[j]) and np.isfinite(v[j]) and abs(v[j]) < DIVERGED_SPEED
        positions[j] = signs[j] * q[j]
        if periodic[j]:
            wrapped = positions[j] % (2.0 * np.pi)
            positions[j] = wrapped if wrapped < 2.0 * np.pi else 0.0  # a tiny negative angle rounds up to 2 pi
        velocities[j] = signs[j] * v[j]
    return sane


@njit(cache=True, nogil=True)
def end_step(q, v_next, dt, signs, periodic, q_out, v_out, positions, velocities):  # pragma: no cover - compiled
    """DART's semi-implicit integration from the step's end velocities v+ (v_free, or the LCP's): q+ = q + dt v+,
    as ``World.step`` integrates these joints, whose positions are vectors; the new state also in project
    coordinates. False if it is not sane."""
    for j in range(q.shape[0]):
        v_out[j] = v_next[j]
        q_out[j] = q[j] + dt * v_next[j]
    return to_project(q_out, v_out, signs, periodic, positions, velocities)


@njit(cache=True, nogil=True)
def all_finite(values):  # pragma: no cover - compiled
    return np.isfinite(values).all()
