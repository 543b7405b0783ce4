"""The nearest pose inside the box with C(q) >= margin: Newton steps on the distance field.

C is the signed distance to the limit (|dC/dq| close to 1), so q + (m - C) dC/dq / |dC/dq|^2 lands on the
level set C = m to first order, moving along the shortest way there; each iteration is one batched
evaluation of the poses still short, and the box is kept by clipping. Poses that the steps cannot bring
to the margin (a pose deep in a pocket of the invalid set) restart from the first pose at the margin on
the segment to the nearest of a fixed set of poses well inside it. Poses already at the margin come back
unchanged. Vectorised over poses. Why and how well: docs/distance.md.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .kinematics import check_poses
from .limbs import wrapped_difference
from .model import LimbModel, at_margin, check_margin

MAX_ITERATIONS = 6  # batched evaluations of the poses still short, per pass
MAX_STEP = 0.35  # radians per iteration: within the reach of one linearisation of a distance
STALLED = 0.25  # a step that closes less than this share of the gap to the margin has met a local maximum
OVERSHOOT = np.radians(0.1)  # aimed past the margin, so that round-off does not land just short of it
# Radians a moved answer (projection's, IK's) keeps beyond the margin: float32 evaluations of one pose differ with
# the batch they are in and the path (batched or one-pose) by up to 2.4e-7 rad (measured), so that any later
# evaluation (CheckPose, one pose at a time) judges it at the margin too.
ROUND_OFF = 1e-6
ANCHOR_CLEARANCE = np.radians(3.0)  # the anchors lie this far beyond the margin
SEGMENT_POINTS = 4  # grid steps on the segment to an anchor (the anchor itself is not evaluated again) ...
BISECTIONS = 2  # ... then halvings of the step that crosses the margin: the first point there to 1/16


@dataclass(frozen=True)
class Projection:
    positions: np.ndarray  # (N, n_dof)
    value: np.ndarray  # (N,) C at the answer
    success: np.ndarray  # (N,) bool: inside the box with C >= margin
    distance: np.ndarray  # (N,) |answer - input| in radians (full circles on the circle)
    evaluations: int  # batched evaluations spent, counted in poses / N


ANCHOR_COUNT = 4096  # anchors at most per margin
ANCHOR_DRAWS = 20 * ANCHOR_COUNT  # poses of the box drawn (once per network) to pick them from


@functools.cache
def _anchor_draws(model: LimbModel) -> tuple[np.ndarray, np.ndarray]:
    """The box poses (ANCHOR_DRAWS, n_dof) anchors are picked from, and C at each: evaluated once per network,
    so that a request's margin, whatever it is, costs no evaluation and holds no memory."""
    q = model.spec.sample_box(ANCHOR_DRAWS, np.random.default_rng(0))
    return q, model.value(q)


def _anchors_beyond(model: LimbModel, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(the anchor draws beyond the margin by ANCHOR_CLEARANCE, at most ANCHOR_COUNT; all the draws; C at each)."""
    q, value = _anchor_draws(model)
    return q[value >= margin + ANCHOR_CLEARANCE][:ANCHOR_COUNT], q, value


def valid_anchors(model: LimbModel, margin: float) -> np.ndarray:
    """Poses (<= ANCHOR_COUNT, n_dof) beyond the margin by ANCHOR_CLEARANCE, spread over the box; ValueError if
    none is, the margin being beyond what the network reaches (a leg's C reaches about 0.47 rad)."""
    anchors, q, value = _anchors_beyond(model, margin)
    if not len(anchors):
        raise ValueError(
            f"{model.name}: margin {margin:.4f} rad ({np.degrees(margin):.1f}°) is beyond what the network "
            f"reaches: of {len(q):,} poses across the box none has C >= {margin + ANCHOR_CLEARANCE:.4f} rad "
            f"(the margin plus {np.degrees(ANCHOR_CLEARANCE):g}°); the most is {value.max():.4f} rad"
        )
    return anchors


def start_anchors(model: LimbModel) -> np.ndarray:
    """Poses (<= ANCHOR_COUNT, n_dof) to start a search without the learned limit from: the anchors at the safety
    margin, or, where the box holds none (a URDF's narrow joint limits), poses spread over it."""
    anchors, q, _ = _anchors_beyond(model, model.default_margin)
    return anchors if len(anchors) else q[:ANCHOR_COUNT]


def joint_difference(model: LimbModel, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b, the full-circle DOFs' parts the short way round the circle (in [-pi, pi))."""
    return wrapped_difference(a, b, model.spec.periodic)


def joint_distance(model: LimbModel, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) the joint-space distance of docs/distance.md: Euclidean, full-circle DOFs on the circle."""
    return np.linalg.norm(joint_difference(model, a, b), axis=-1)


def nearest_anchors(model: LimbModel, q: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """For each pose of the box (N, n_dof), the nearest anchor by joint_distance: a k-d tree on the torus of
    the full-circle DOFs (the bounded ones shifted to start at 0, their period wider than twice their range),
    queried on all cores as a batched evaluation runs (a query on one took as long as one evaluation)."""
    spec = model.spec
    period = np.where(spec.periodic, 2.0 * np.pi, 2.0 * (spec.upper - spec.lower) + 1.0)
    start = np.where(spec.periodic, 0.0, spec.lower)

    def on_torus(poses: np.ndarray) -> np.ndarray:
        return np.mod(poses - start, period)

    _, index = cKDTree(on_torus(anchors), boxsize=period).query(on_torus(q), workers=-1)
    return anchors[index]


def _newton(
    model: LimbModel, q: np.ndarray, values: np.ndarray, active: np.ndarray, margin: float
) -> tuple[int, np.ndarray]:
    """Newton steps towards C = margin + OVERSHOOT for the poses ``active`` (q and their C in ``values``, in
    place: every pose leaves at a pose it was evaluated at); returns the poses evaluated and those that stalled
    short of the margin (a local maximum of C, or still short at the end). A pose as given passes at the
    margin (it comes back unchanged); a stepped one must pass it by ROUND_OFF.

    At a face of the box the gradient's outward part is dropped, so the steps slide along the face."""
    spec, evaluated = model.spec, 0
    stalled, previous = [], np.full(len(q), -np.inf)
    for iteration in range(MAX_ITERATIONS):
        if not active.size:
            break
        value, grad = model.evaluate(q[active])
        evaluated += len(active)
        values[active] = value
        short = value < margin + (ROUND_OFF if iteration else 0.0)
        active, value, grad, gap_before = active[short], value[short], grad[short], margin - previous[active[short]]
        stuck = (value - previous[active] < STALLED * gap_before) | (iteration == MAX_ITERATIONS - 1)
        stalled.append(active[stuck])  # not stepped: they stay where they were evaluated
        active, value, grad = active[~stuck], value[~stuck], grad[~stuck]
        previous[active] = value
        here = q[active]
        outward = ((here <= spec.lower) & (grad < 0)) | ((here >= spec.upper) & (grad > 0))
        grad = np.where(outward & ~spec.periodic, 0.0, grad)
        norm2 = np.maximum(np.sum(grad * grad, axis=1), 1e-12)
        step = ((margin + OVERSHOOT - value) / norm2)[:, None] * grad
        length = np.linalg.norm(step, axis=1)
        step *= np.minimum(1.0, MAX_STEP / np.maximum(length, 1e-12))[:, None]
        q[active] = spec.clip_to_box(here + step)
    return evaluated, np.concatenate(stalled) if stalled else np.zeros(0, dtype=int)


def _first_at_margin(model: LimbModel, start: np.ndarray, anchor: np.ndarray, margin: float) -> tuple[np.ndarray, int]:
    """On each segment start -> anchor (the anchor beyond the margin; the segment takes the short way round the
    full-circle DOFs, as nearest_anchors measures), a point with C >= margin + ROUND_OFF close to the
    first one: the inner points of a grid of SEGMENT_POINTS steps, then BISECTIONS halvings of the step that
    crosses the margin. Returns the points and the poses evaluated (the anchor is not evaluated again)."""
    grid = np.linspace(0.0, 1.0, SEGMENT_POINTS + 1)[1:]
    direction = joint_difference(model, anchor, start)  # the short way round on full-circle DOFs
    inner = start[:, None] + grid[None, :-1, None] * direction[:, None]
    goal = margin + ROUND_OFF
    reached = model.value(inner.reshape(-1, start.shape[1])).reshape(len(start), -1) >= goal
    high = grid[np.argmax(np.concatenate([reached, np.ones((len(start), 1), bool)], axis=1), axis=1)]
    low = high - 1.0 / SEGMENT_POINTS
    for _ in range(BISECTIONS):
        middle = 0.5 * (low + high)
        above = model.value(start + middle[:, None] * direction) >= goal
        high, low = np.where(above, middle, high), np.where(above, low, middle)
    return start + high[:, None] * direction, len(start) * (SEGMENT_POINTS - 1 + BISECTIONS)


def project_to_valid(model: LimbModel, q0: np.ndarray, margin: float | None = None) -> Projection:
    """Move each pose (N, n_dof) to a nearby pose inside the box with C >= margin (radians; None: the limb's
    safety margin, as solve_ik and the node's services default to)."""
    spec = model.spec
    q0 = check_poses(spec, q0)
    margin = check_margin(model.default_margin if margin is None else margin)
    anchors = valid_anchors(model, margin)  # first: a margin the network cannot reach is refused, not tried
    q = np.where(spec.in_box(q0)[:, None], q0, spec.clip_to_box(q0))  # in the box within its tolerance: as given
    value = np.empty(len(q))
    evaluated, stuck = _newton(model, q, value, np.arange(len(q)), margin)
    if stuck.size:
        nearest = nearest_anchors(model, spec.clip_to_box(q0[stuck]), anchors)
        q[stuck], spent = _first_at_margin(model, q[stuck], nearest, margin)
        evaluated += spent + _newton(model, q, value, stuck, margin)[0]  # evaluates them there first
    return Projection(
        positions=q,
        value=value,
        success=at_margin(spec.in_box(q), value, margin),
        distance=joint_distance(model, q, q0),
        evaluations=-(-evaluated // max(1, len(q))),
    )
