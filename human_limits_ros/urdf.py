"""URDF limb maps: a human model's joint values to a limb's coordinates q and back (docs/urdf.md).

``UrdfLimb.from_urdf`` reads a URDF with pinocchio and takes the revolute joints between a limb's torso link
and its end link (a leg's toe link, where there is one). ``to_limb`` runs the URDF's own forward kinematics
(the chain's placements and axes as pinocchio reads them, all poses at once: chain.py), takes the directions
of the upper segment, the lower one and, for a leg, the foot, in this package's body frame, and inverts
kinematics.forward_kinematics on them (``coordinates``); dq/dq_urdf comes by the chain rule. ``from_limb``
goes back by damped Gauss-Newton on the directions within the URDF's limits. A DOF the URDF lacks is held at
``spec.neutral``. The straight elbow or knee, the Euler singularity and the costs: docs/urdf.md.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from itertools import pairwise
from pathlib import Path

import numpy as np
import pinocchio as pin
import yaml

from .chain import RevoluteChain
from .directions import chord_angle, coordinates, normalised, segment_directions
from .kinematics import check_poses
from .limbs import DOWN, FLEXION_DOF, FORWARD, JointBox, LimbSpec, frozen, get_limb

SEGMENT_LINKS = ("torso", "upper", "lower", "end")
TOE = "toe"
REP103 = {"forward": "x", "left": "y", "up": "z"}
# The body frame's forward, left and up axes (docs/conventions.md): the agent faces -z, +y is up.
BODY_AXES = np.stack([FORWARD, np.cross(np.negative(DOWN), FORWARD), np.negative(DOWN)], axis=1)
RANK_TOLERANCE = 1e-6  # singular values of the directions' Jacobian that count as motion
REVOLUTE = re.compile(r"JointModel(R[XYZ]|RevoluteUnaligned|RUB[XYZ]|RevoluteUnboundedUnaligned)")
PROBES = 16  # configurations spread over the URDF's limits that the construction checks look at
SOLVER_ITERATIONS = 100
TRACKING_ITERATIONS = 10  # from_limb following a motion from its previous answer
SOLVER_TOLERANCE = 1e-10  # rad: the direction residual at which Gauss-Newton stops
REACHED = 1e-7  # rad: from_limb restarts a pose whose directions are further off than this
RESTARTS = 8


def one_line(text: object) -> str:
    """An error's text on one line, for refusals of one line."""
    return " ".join(str(text).split())


def _axis_vector(name: str, value: str | Sequence[float]) -> np.ndarray:
    if isinstance(value, str):
        match = re.fullmatch(r"\s*([+-]?)\s*([xyz])\s*", value)
        if match is None:
            raise ValueError(f"body_axes: {name} must be an axis of the torso frame like 'x' or '-z', got {value!r}")
        vector = np.zeros(3)
        vector["xyz".index(match[2])] = -1.0 if match[1] == "-" else 1.0
        return vector
    vector = np.asarray(value, dtype=float)
    if vector.shape != (3,) or not np.all(np.isfinite(vector)) or np.linalg.norm(vector) < 1e-9:
        raise ValueError(f"body_axes: {name} must be 3 finite numbers, not all zero, got {value!r}")
    return vector / np.linalg.norm(vector)


def body_rotation(body_axes: Mapping[str, str | Sequence[float]] | None = None) -> np.ndarray:
    """(3, 3) taking torso-frame coordinates to the body frame's, from the torso frame's forward, left and
    up axes (each 'x', '-y', ... or a 3-vector in the torso frame; default REP-103: x, y, z)."""
    axes = dict(REP103 if body_axes is None else body_axes)
    if set(axes) != set(REP103):
        raise ValueError(f"body_axes needs exactly the keys forward, left, up, got {', '.join(map(str, axes))}")
    rows = np.stack([_axis_vector(name, axes[name]) for name in ("forward", "left", "up")])
    if not np.allclose(rows @ rows.T, np.eye(3), atol=1e-6) or np.linalg.det(rows) < 0:
        raise ValueError(f"body_axes must be orthogonal and right-handed (forward x left = up), got {axes}")
    return BODY_AXES @ rows


def _read_urdf(urdf: str | os.PathLike) -> str:
    if isinstance(urdf, str) and urdf.lstrip().startswith("<"):
        return urdf
    path = Path(urdf)
    if not path.is_file():
        raise ValueError(f"URDF file {path} not found (pass the URDF's XML text or a path to it)")
    return path.read_text()


def _unreachable(spec: LimbSpec, links: dict[str, str], joints: tuple[str, ...], rank: int) -> ValueError:
    """The refusal of joints that move the segment directions in fewer dimensions than the pose space has."""
    needed = 2 * (len(links) - 2)
    return ValueError(
        f"{spec.name}: the joints between {links['torso']!r} and {list(links.values())[-1]!r} "
        f"({', '.join(joints) or 'none'}) move the segment directions in only {rank} of the {needed} dimensions "
        f"of the {spec.kind}'s pose space"
    )


def _frame_parents(model: pin.Model, frame: int) -> list[int]:
    """The frames above ``frame``, nearest first, up to the universe."""
    parents = []
    while frame != 0:
        frame = model.frames[frame].parentFrame
        parents.append(frame)
    return parents


@dataclass(frozen=True, eq=False)
class UrdfLimb:
    """One limb of a URDF human mapped to this package's limb coordinates (docs/urdf.md)."""

    spec: LimbSpec
    links: dict[str, str]  # torso, upper, lower, end[, toe] -> the URDF's link names
    joint_names: tuple[str, ...]  # the URDF joints read, torso to tip: the columns of J
    lower: np.ndarray  # the URDF's joint limits of joint_names (rad; ±inf for continuous joints)
    upper: np.ndarray
    held: tuple[str, ...]  # this limb's DOFs the URDF lacks, held at spec.neutral (a leg without a toe link)
    inert: tuple[str, ...]  # URDF joints that move no segment direction: zero gradient, from_limb keeps them
    torso_to_body: np.ndarray  # (3, 3): torso-frame coordinates to the body frame's
    _chain: RevoluteChain  # joint_names rooted at the torso link, one frame per link after the torso

    @classmethod
    def from_urdf(
        cls,
        urdf: str | os.PathLike,
        limb: str,
        links: Mapping[str, str],
        body_axes: Mapping[str, str | Sequence[float]] | None = None,
    ) -> UrdfLimb:
        """Map ``limb`` of a URDF (its XML text, or a path) from the links that bound its segments.

        ``links``: torso, upper (upper arm or thigh), lower (forearm or shank), end (hand or foot), and for a
        leg optionally toe; each link's origin is the segment's joint point. ``body_axes``: the torso link's
        forward, left and up axes (default REP-103). Refused with a ValueError of one line: a missing link,
        links that are not a chain, a non-revolute joint among them, or joints that cannot move the
        segment directions over the limb's pose space.
        """
        spec = get_limb(limb)
        links = cls._checked_links(spec, links)
        torso_to_body = body_rotation(body_axes)
        try:
            full = pin.buildModelFromXML(_read_urdf(urdf))
        except (RuntimeError, ValueError) as error:
            raise ValueError(f"{spec.name}: not a readable URDF ({one_line(error)})") from None
        roles = list(links)
        frames = {}
        for role in roles:
            if not full.existFrame(links[role], pin.FrameType.BODY):
                raise ValueError(f"{spec.name}: link {links[role]!r} ({role}) is not in the URDF")
            frames[role] = full.getFrameId(links[role], pin.FrameType.BODY)
        for parent, child in pairwise(roles):
            if frames[parent] not in _frame_parents(full, frames[child]):
                raise ValueError(
                    f"{spec.name}: the links are not a chain: {links[child]!r} ({child}) does not hang from "
                    f"{links[parent]!r} ({parent}); the order is {' -> '.join(roles)}"
                )
        torso = full.frames[frames["torso"]]
        supports = list(full.supports[full.frames[frames[roles[-1]]].parentJoint])
        chain = supports[supports.index(torso.parentJoint) + 1 :]
        if not chain:  # (pinocchio crashes on a model without joints)
            raise _unreachable(spec, links, (), 0)
        for joint in chain:
            if not REVOLUTE.fullmatch(full.joints[joint].shortname()):
                raise ValueError(
                    f"{spec.name}: joint {full.names[joint]!r} between {links['torso']!r} and {links[roles[-1]]!r} "
                    f"is a {full.joints[joint].shortname()}: only revolute joints can move a limb"
                )
        model = pin.Model()
        index = {torso.parentJoint: 0}
        to_torso = torso.placement.inverse()

        def placement(parent_joint: int, placement: pin.SE3) -> pin.SE3:
            return to_torso * placement if parent_joint == torso.parentJoint else placement

        for joint in chain:
            parent = full.parents[joint]
            index[joint] = model.addJoint(
                index[parent], full.joints[joint], placement(parent, full.jointPlacements[joint]), full.names[joint]
            )
        ids = []
        for role in roles[1:]:
            frame = full.frames[frames[role]]
            pose = placement(frame.parentJoint, frame.placement)
            ids.append(model.addFrame(pin.Frame(role, index[frame.parentJoint], pose, pin.FrameType.OP_FRAME)))
        unbounded = np.array([full.joints[j].nq == 2 for j in chain], dtype=bool)
        lower = np.where(unbounded, -np.inf, full.lowerPositionLimit[[full.joints[j].idx_q for j in chain]])
        upper = np.where(unbounded, np.inf, full.upperPositionLimit[[full.joints[j].idx_q for j in chain]])
        foot_dofs = tuple(spec.dof_names[k] for k, axis in enumerate(spec.joint_axes) if axis.point == 2)
        mapped = cls(
            spec=spec,
            links=links,
            joint_names=tuple(full.names[j] for j in chain),
            lower=lower,
            upper=upper,
            held=foot_dofs if spec.kind == "leg" and TOE not in links else (),
            inert=(),
            torso_to_body=torso_to_body,
            _chain=RevoluteChain.from_model(model, ids),
        )
        return mapped._checked()

    @staticmethod
    def _checked_links(spec: LimbSpec, links: Mapping[str, str]) -> dict[str, str]:
        allowed = (*SEGMENT_LINKS, TOE) if spec.kind == "leg" else SEGMENT_LINKS
        given = dict(links)
        missing = [key for key in SEGMENT_LINKS if key not in given]
        unknown = [key for key in given if key not in allowed]
        if missing or unknown:
            raise ValueError(
                f"{spec.name}: links needs the keys {', '.join(allowed)} ({'toe optional; ' if TOE in allowed else ''}"
                f"missing: {', '.join(missing) or 'none'}; unknown: {', '.join(map(str, unknown)) or 'none'})"
            )
        for key, name in given.items():
            if not isinstance(name, str) or not name:
                raise ValueError(f"{spec.name}: link {key} must be a link name, got {name!r}")
        if len(set(given.values())) < len(given):
            raise ValueError(f"{spec.name}: the links are not a chain: a link is named twice ({given})")
        return {key: given[key] for key in allowed if key in given}

    def _checked(self) -> UrdfLimb:
        """Refuse a chain that cannot move the directions over the pose space; find the inert joints."""
        probes = self.joint_box.sample_box(PROBES, np.random.default_rng(0))
        vectors, derivative = self._segments(probes, jacobian=True)
        lengths = np.linalg.norm(vectors, axis=-1)
        names = (*self.links.values(),)
        for k in range(vectors.shape[1]):
            if lengths[:, k].min() < 1e-9:
                raise ValueError(
                    f"{self.spec.name}: links {names[k + 1]!r} and {names[k + 2]!r} coincide: that segment has "
                    f"no direction"
                )
        directions = vectors / lengths[..., None]
        tangent = np.eye(3) - directions[..., :, None] * directions[..., None, :]
        motion = (tangent @ derivative / lengths[..., None, None]).reshape(len(probes), -1, len(self.joint_names))
        rank = max(int(np.sum(s > RANK_TOLERANCE)) for s in np.linalg.svd(motion, compute_uv=False))
        if rank < 2 * vectors.shape[1]:
            raise _unreachable(self.spec, self.links, self.joint_names, rank)
        still = np.all(np.linalg.norm(motion, axis=1) < 1e-9, axis=0)
        return replace(self, inert=tuple(name for name, s in zip(self.joint_names, still, strict=True) if s))

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def continuous(self) -> np.ndarray:
        """(n_joints,) bool: continuous joints (no limits), measured on the circle."""
        return np.isinf(self.lower) & np.isinf(self.upper)

    @cached_property
    def joint_box(self) -> JointBox:
        """The joints' box: their limits, a continuous joint over [-pi, pi) on the circle; its neutral pose the
        URDF's zero clipped to the limits (from_limb's start). What poses of the joints are drawn from."""
        continuous = self.continuous
        return JointBox(name=f"{self.spec.name} within the URDF's joint limits", dof_names=self.joint_names,
                        lower=frozen(np.where(continuous, -np.pi, self.lower)),
                        upper=frozen(np.where(continuous, np.pi, self.upper)), periodic=frozen(continuous),
                        neutral=frozen(np.clip(np.zeros(self.n_joints), self.lower, self.upper)))  # fmt: skip

    @property
    def segment_lengths(self) -> tuple[float, ...]:
        """The URDF's segment lengths (m), root to tip (upper arm, forearm / thigh, shank[, foot]): the distances
        between the links' origins, at the URDF's zero pose clipped to its limits (docs/urdf.md; a chain whose
        joints move a link's origin, as the ISB knee's rotation does the shank's by 2 cm, has other lengths
        elsewhere)."""
        vectors, _ = self._segments(self.joint_box.neutral[None], jacobian=False)
        return tuple(float(length) for length in np.linalg.norm(vectors[0], axis=-1))

    def _joint_values(self, q_urdf: np.ndarray) -> np.ndarray:
        q_urdf = np.asarray(q_urdf, dtype=float)
        if q_urdf.ndim not in (1, 2) or q_urdf.shape[-1] != self.n_joints:
            raise ValueError(
                f"{self.spec.name}: URDF joint values must have shape ({self.n_joints},) or (N, {self.n_joints}) "
                f"({', '.join(self.joint_names)}), got {q_urdf.shape}"
            )
        if not np.all(np.isfinite(q_urdf)):
            raise ValueError(f"{self.spec.name}: URDF joint values hold NaN or inf")
        return q_urdf

    def _segments(self, q_urdf: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """Segment vectors (N, n_segments, 3) in the body frame and their derivative (N, n_segments, 3, n_joints),
        by the chain's forward kinematics, all poses at once."""
        points, derivative = self._chain.points(q_urdf, jacobian)
        vectors = np.diff(points, axis=1) @ self.torso_to_body.T
        return vectors, (self.torso_to_body @ np.diff(derivative, axis=1) if jacobian else None)

    def directions(self, q_urdf: np.ndarray, jacobian: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """The URDF's unit segment directions (N, n_segments, 3) in the body frame: upper, lower and, with a toe
        link, the foot; with ``jacobian`` also their derivative (N, n_segments, 3, n_joints)."""
        q_urdf = np.atleast_2d(self._joint_values(q_urdf))
        vectors, derivative = self._segments(q_urdf, jacobian)
        directions, lengths = normalised(vectors)
        if not jacobian:
            return directions, None
        tangent = np.eye(3) - directions[..., :, None] * directions[..., None, :]
        return directions, tangent @ derivative / lengths[..., None, None]

    def to_limb(self, q_urdf: np.ndarray, jacobian: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """q (n_dof,) or (N, n_dof) for URDF joint values (n_joints,) or (N, n_joints), and J = dq/dq_urdf
        (..., n_dof, n_joints): rows of held DOFs and columns of inert joints are zero. Values outside the
        URDF's limits are mapped as they are.

        J solves D J = dd/dq_urdf in the least-squares sense, D the derivative of this package's segment
        directions at q: exact where the map is smooth; at a straight elbow/knee or the Euler singularity, where
        it is not, the smallest dq that best follows the directions (docs/urdf.md).
        """
        values = self._joint_values(q_urdf)
        directions, derivative = self.directions(values, jacobian)
        q = coordinates(self.spec, directions)
        if not jacobian:
            return (q[0] if values.ndim == 1 else q), None
        n_segments = directions.shape[1]
        free = [self.spec.dof_names.index(name) for name in self.spec.dof_names if name not in self.held]
        _, ours = segment_directions(self.spec, q, jacobian=True)
        ours = ours[:, :n_segments][..., free].reshape(len(q), 3 * n_segments, len(free))
        theirs = derivative.reshape(len(q), 3 * n_segments, self.n_joints)
        jac = np.zeros((len(q), self.spec.n_dof, self.n_joints))
        # Where D has full rank, (D^T D)^-1 D^T E; near the degenerate poses the pseudo-inverse.
        degenerate = (np.abs(np.sin(q[:, FLEXION_DOF])) < 1e-3) | (np.abs(np.cos(q[:, 1])) < 1e-3)
        if n_segments == 3:
            degenerate |= np.abs(np.cos(q[:, 5])) < 1e-3
        regular, singular = np.flatnonzero(~degenerate), np.flatnonzero(degenerate)
        if len(regular):
            d, d_t = ours[regular], np.swapaxes(ours[regular], 1, 2)
            jac[regular[:, None], free] = np.linalg.solve(d_t @ d, d_t @ theirs[regular])
        if len(singular):
            jac[singular[:, None], free] = np.linalg.pinv(ours[singular], rcond=1e-10) @ theirs[singular]
        jac[..., [self.joint_names.index(name) for name in self.inert]] = 0.0
        return (q[0], jac[0]) if values.ndim == 1 else (q, jac)

    def direction_error(self, q_urdf: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(N,) or scalar: the largest angle (rad) between the URDF's segment directions and those of q."""
        values = self._joint_values(q_urdf)
        theirs, _ = self.directions(values)
        ours, _ = segment_directions(self.spec, check_poses(self.spec, np.atleast_2d(q)))
        gap = np.linalg.norm(theirs - ours[:, : theirs.shape[1]], axis=-1)
        error = np.max(chord_angle(gap), axis=-1)
        return error[0] if values.ndim == 1 and np.ndim(q) == 1 else error

    def from_limb(self, q: np.ndarray, seed: np.ndarray | None = None, tracking: bool = False,
                  within_limits: bool = True) -> np.ndarray:  # fmt: skip
        """URDF joint values (n_joints,) or (N, n_joints) whose segment directions are those of q.

        Damped Gauss-Newton on the direction residuals, starting at ``seed`` (default: the URDF's zero,
        clipped to its limits) and staying within the URDF's limits; a pose still off by more than 1e-7 rad
        is solved again at 8 fixed configurations spread over the limits, and the best answer kept. With
        ``tracking`` (a motion followed from its previous answer, the seed) neither: at most 10 iterations.
        ``within_limits`` false lets the joints go beyond the URDF's limits. Inert joints keep the seed's
        values; held DOFs of q are ignored. Where the URDF cannot reach q (its limits, its missing DOFs), the
        answer is the nearest directions it found: ``direction_error`` says how far.
        """
        q = np.asarray(q, dtype=float)
        poses = check_poses(self.spec, np.atleast_2d(q))
        target, _ = segment_directions(self.spec, poses)
        target = target[:, : len(self._chain.frame_joints) - 1]
        start = np.zeros(self.n_joints) if seed is None else self._joint_values(seed)
        lower, upper = (self.lower, self.upper) if within_limits else (-np.inf, np.inf)
        start = np.clip(np.broadcast_to(start, (len(poses), self.n_joints)), lower, upper)
        iterations = TRACKING_ITERATIONS if tracking else SOLVER_ITERATIONS
        solution, error = self._solve(target, start, iterations, within_limits)
        retry = np.flatnonzero(error > REACHED) if not tracking else np.zeros(0, dtype=int)
        if len(retry):
            tried = np.tile(self.joint_box.sample_box(RESTARTS, np.random.default_rng(1)), (len(retry), 1))
            inert = [self.joint_names.index(name) for name in self.inert]
            tried[:, inert] = np.repeat(start[retry][:, inert], RESTARTS, axis=0)
            others, other_error = self._solve(np.repeat(target[retry], RESTARTS, axis=0), tried, SOLVER_ITERATIONS,
                                              within_limits)  # fmt: skip
            best = np.argmin(other_error.reshape(len(retry), RESTARTS), axis=1)
            pick = np.arange(len(retry)) * RESTARTS + best
            better = other_error[pick] < error[retry]
            solution[retry[better]] = others[pick[better]]
        return solution[0] if q.ndim == 1 else solution

    def _solve(self, target: np.ndarray, start: np.ndarray, iterations: int, within_limits: bool
               ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """Damped Gauss-Newton (Levenberg-Marquardt) on the direction residuals within the limits: a joint at
        a limit that the gradient pushes outwards is left out of the step, the others' step is clipped."""
        free = np.array([name not in self.inert for name in self.joint_names])
        lower, upper = (self.lower[free], self.upper[free]) if within_limits else (-np.inf, np.inf)
        x = start.copy()
        directions, derivative = self.directions(x, jacobian=True)
        residual = (directions - target).reshape(len(x), -1)
        cost = np.sum(residual**2, axis=-1)
        damping = np.full(len(x), 1e-3)
        for _ in range(iterations):
            active = np.flatnonzero((cost > SOLVER_TOLERANCE**2) & (damping < 1e10))
            if not len(active):
                break
            e = derivative[active].reshape(len(active), residual.shape[1], self.n_joints)[..., free]
            gradient = (np.swapaxes(e, 1, 2) @ residual[active, :, None])[..., 0]
            here = x[active][:, free]
            moving = ~(((here <= lower) & (gradient > 0)) | ((here >= upper) & (gradient < 0)))
            normal = np.swapaxes(e, 1, 2) @ e * (moving[:, :, None] & moving[:, None, :])
            scale = damping[active, None] * np.diagonal(normal, axis1=1, axis2=2) + 1e-9  # Marquardt, kept regular
            step = -np.linalg.solve(normal + scale[:, :, None] * np.eye(len(scale[0])), (gradient * moving)[..., None])
            trial = x[active].copy()
            trial[:, free] = np.clip(here + step[..., 0], lower, upper)
            trial_directions, trial_derivative = self.directions(trial, jacobian=True)
            trial_residual = (trial_directions - target[active]).reshape(len(active), -1)
            trial_cost = np.sum(trial_residual**2, axis=-1)
            better = trial_cost < cost[active]
            chosen = active[better]
            x[chosen], residual[chosen], cost[chosen] = trial[better], trial_residual[better], trial_cost[better]
            derivative[chosen] = trial_derivative[better]
            damping[active] = np.where(better, np.maximum(damping[active] / 3.0, 1e-9), damping[active] * 5.0)
        final, _ = self.directions(x)
        gap = np.linalg.norm(final - target, axis=-1)
        return x, np.max(chord_angle(gap), axis=-1)


@dataclass(frozen=True)
class LinksConfig:
    """A links configuration file: the links per limb and the torso frame's axes."""

    limbs: dict[str, dict[str, str]]
    body_axes: dict[str, str | tuple[float, ...]] | None  # as body_rotation takes them

    def limb_map(self, urdf: str | os.PathLike, limb: str) -> UrdfLimb:
        if limb not in self.limbs:
            raise ValueError(f"the links configuration has no {limb} (it has {', '.join(self.limbs)})")
        return UrdfLimb.from_urdf(urdf, limb, self.limbs[limb], self.body_axes)


def load_links(path: str | os.PathLike, **substitutions: str) -> LinksConfig:
    """Read a links configuration (config/ros4hri_links.yaml), each ``{name}`` replaced by its substitution.

    ``body_axes`` maps forward, left and up each to an axis name ('x', '-z') or a 3-vector of numbers, kept as
    a string or a tuple of floats for ``body_rotation``, which checks them here: ValueError naming the file."""
    path = Path(path)
    try:
        tree = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise ValueError(f"{path}: not a readable links configuration ({one_line(error)})") from None
    if not isinstance(tree, dict) or not isinstance(tree.get("limbs"), dict):
        raise ValueError(f"{path}: a links configuration needs a mapping 'limbs: {{<limb>: {{torso: ..., ...}}}}'")

    def substituted(text: object) -> str:
        def value(match: re.Match) -> str:
            if match[1] not in substitutions:
                raise ValueError(f"{path}: {match[0]} in {text!r} needs a value (load_links(..., {match[1]}=...))")
            return str(substitutions[match[1]])

        return re.sub(r"\{(\w+)\}", value, str(text))

    limbs = {}
    for limb, links in tree["limbs"].items():
        get_limb(limb)
        if not isinstance(links, dict):
            raise ValueError(f"{path}: limbs.{limb} must map torso, upper, lower, end[, toe] to link names")
        limbs[limb] = {role: substituted(name) for role, name in links.items()}
    axes = tree.get("body_axes")
    if axes is None:
        return LinksConfig(limbs=limbs, body_axes=None)
    form = "an axis like 'x' or '-z' or 3 numbers like [1, 0, 0]"
    if not isinstance(axes, dict):
        raise ValueError(f"{path}: body_axes must map forward, left and up each to {form}, got {axes!r}")

    def axis(key: object, value: object) -> str | tuple[float, ...]:
        if isinstance(value, str):
            return value
        if isinstance(value, list) and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            try:
                return tuple(float(v) for v in value)
            except OverflowError:  # an integer beyond floats
                pass
        raise ValueError(f"{path}: body_axes: {key} must be {form}, got {value!r}")

    body_axes = {str(key): axis(key, value) for key, value in axes.items()}
    try:
        body_rotation(body_axes)
    except ValueError as error:
        raise ValueError(f"{path}: {one_line(error)}") from None
    return LinksConfig(limbs=limbs, body_axes=body_axes)
