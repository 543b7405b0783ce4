"""The one table of limb definitions that every layer reads.

Joint coordinates follow the training code of Jiang & Liu (ICRA 2018); see
docs/conventions.md. Right limbs use the same formulas and the same
body-frame axes as the left ones, rooted at the right shoulder/hip, so their
default joint names name axes, not anatomy. A right pose maps to the left
limb's coordinates ("canonical" coordinates, which the networks' features
read) by flipping the sign of the rotations about z and y.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

TWO_PI = 2.0 * np.pi
BOX_TOLERANCE = 1e-6  # radians
FLEXION_DOF = 3  # the elbow or the knee: the fourth DOF of every limb (the DOF tables below)


@dataclass(frozen=True)
class JointAxis:
    """One DOF as a rotation of the chain's current frame: Rot_axis(sign * q)."""

    axis: int  # 0 = x, 1 = y, 2 = z of the frame the rotation acts in
    sign: float  # the conventions' minus signs (Rx(-q2) at the shoulder, Rx(-q4) at the knee)
    point: int  # index into point_names of the joint this DOF rotates about


@dataclass(frozen=True)
class JointBox:
    """Named coordinates (radians), their box and a neutral pose: a limb's DOFs and training box (LimbSpec), or the
    joints of a URDF that move a limb and their limits (urdf_joints.JointSpaceModel). What projection and IK
    search in."""

    name: str
    dof_names: tuple[str, ...]
    lower: np.ndarray  # radians
    upper: np.ndarray
    periodic: np.ndarray  # full-circle coordinates: the box samples them over [lower, upper), it does not bound them
    neutral: np.ndarray  # a relaxed, valid pose: start of IK (and of the simulator, in a limb's q)

    @cached_property  # read on the simulator's per-step path
    def n_dof(self) -> int:
        return len(self.dof_names)

    def in_box(self, q: np.ndarray) -> np.ndarray:
        """(N,) bool: every bounded coordinate inside its closed box interval, every full-circle one finite."""
        return ~np.any(self.outside(q), axis=-1)

    def outside(self, q: np.ndarray) -> np.ndarray:
        """(..., n_dof) bool: the coordinates that leave the box, bounded ones beyond a face, full-circle ones
        not finite. A coordinate within BOX_TOLERANCE of a face counts as inside: a simulator's limit solver
        leaves positions that far out while resting on a face."""
        inside = (q >= self.lower - BOX_TOLERANCE) & (q <= self.upper + BOX_TOLERANCE)
        return ~(inside | (self.periodic & np.isfinite(q)))

    def sample_box(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """(count, n_dof) poses drawn uniformly from the box (periodic coordinates over [lower, upper))."""
        return rng.uniform(self.lower, self.upper, size=(count, self.n_dof))

    def clip_to_box(self, q: np.ndarray) -> np.ndarray:
        """The nearest point of the box: bounded coordinates clipped, periodic ones untouched.

        For optimisers that must stay feasible; input poses are never clipped silently.
        """
        return np.where(self.periodic, q, np.clip(q, self.lower, self.upper))

    def restricted(self, indices: np.ndarray) -> JointBox:
        """The box of some of its coordinates."""
        return JointBox(name=self.name, dof_names=tuple(self.dof_names[i] for i in indices),
                        lower=frozen(self.lower[indices]), upper=frozen(self.upper[indices]),
                        periodic=frozen(self.periodic[indices]), neutral=frozen(self.neutral[indices]))  # fmt: skip


@dataclass(frozen=True)
class LimbSpec(JointBox):
    """Everything the project knows about one limb; its box (JointBox) is the training box, in this limb's own
    coordinates."""

    kind: str  # "arm" or "leg": selects forward kinematics and features
    side: str  # "left" or "right"
    mirror_signs: np.ndarray  # q_canonical = mirror_signs * q (all +1 on the left)
    root: np.ndarray  # shoulder or hip in the body frame (metres)
    oracle_joints: tuple[int, ...]  # 1-based oracle joints this limb's points replace
    oracle_bones: tuple[int, ...]  # 1-based oracle bones judged, root to tip
    segment_lengths: tuple[float, ...]  # default bone lengths (metres), root to tip
    point_names: tuple[str, ...]  # root, then one point per segment
    joint_axes: tuple[JointAxis, ...]  # one per DOF, in q order
    segment_directions: tuple[tuple[float, float, float], ...]  # unit, parent frame
    end_effector: str  # the point IK reaches: "wrist" or "heel"

    def outside_box(self, q: np.ndarray) -> str:
        """Where the pose q (n_dof,) leaves the box, in words: "outside the training box in <dof> = <value>
        (box [<low>, <high>]), ..."; for the refusals of a pose."""
        outside = self.outside(q)
        return "outside the training box in " + ", ".join(
            f"{name} = {x:g} (box [{low:g}, {high:g}])"
            for name, x, low, high in zip(np.array(self.dof_names)[outside], q[outside], self.lower[outside],
                                          self.upper[outside], strict=True)
        )  # fmt: skip

    def to_canonical(self, q: np.ndarray) -> np.ndarray:
        """Map this limb's coordinates to the left limb's (identity on the left)."""
        return q * self.mirror_signs


ARM_LOWER = np.array([0.0, 0.0, -2.0 * np.pi / 3.0, 0.0])
ARM_UPPER = np.array([TWO_PI, TWO_PI, np.pi / 3.0, np.pi])
LEG_LOWER = np.array([0.0, 0.0, -np.pi / 2.0, 0.0, -np.pi / 2.0, -np.pi / 2.0])
LEG_UPPER = np.array([TWO_PI, TWO_PI, np.pi / 2.0, np.pi, np.pi / 2.0, np.pi / 2.0])
ARM_MIRROR = np.array([-1.0, 1.0, -1.0, 1.0])
LEG_MIRROR = np.array([-1.0, 1.0, -1.0, 1.0, 1.0, -1.0])
ARM_PERIODIC = np.array([True, True, False, False])
LEG_PERIODIC = np.array([True, True, False, False, False, False])
ARM_AXES = ("shoulder_z", "shoulder_x", "shoulder_y", "elbow")
LEG_AXES = ("hip_z", "hip_x", "hip_y", "knee", "ankle_x", "ankle_y")
# Shoulder/hip R = Rz(q1) Rx(-q2) Ry(q3); elbow Rx(q4); knee Rx(-q4); ankle Rx(q5) Ry(q6).
ARM_JOINT_AXES = (JointAxis(2, 1.0, 0), JointAxis(0, -1.0, 0), JointAxis(1, 1.0, 0), JointAxis(0, 1.0, 1))
LEG_JOINT_AXES = (
    JointAxis(2, 1.0, 0),
    JointAxis(0, -1.0, 0),
    JointAxis(1, 1.0, 0),
    JointAxis(0, -1.0, 1),
    JointAxis(0, 1.0, 2),
    JointAxis(1, 1.0, 2),
)
DOWN, FORWARD = (0.0, -1.0, 0.0), (0.0, 0.0, -1.0)  # the agent faces -z, +y is up


def wrapped_angle(angle: np.ndarray) -> np.ndarray:
    """Angles in [0, 2 pi): np.mod alone rounds a tiny negative angle up to 2 pi itself."""
    wrapped = np.mod(angle, TWO_PI)
    return np.where(wrapped < TWO_PI, wrapped, 0.0)


def wrapped_difference(a: np.ndarray, b: np.ndarray, periodic: np.ndarray | bool = True) -> np.ndarray:
    """a - b, where ``periodic`` (a mask over the last axis, or True for all) the short way round the circle, in
    [-pi, pi): full-circle DOFs and continuous joints (docs/distance.md, "The metric")."""
    difference = np.asarray(a) - np.asarray(b)
    return np.where(periodic, (difference + np.pi) % TWO_PI - np.pi, difference)


def frozen(array: np.ndarray) -> np.ndarray:
    array = np.array(array)
    array.setflags(write=False)
    return array


def _mirrored_box(
    lower: np.ndarray, upper: np.ndarray, signs: np.ndarray, periodic: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The right limb's box: the left box seen through the mirror (periodic DOFs keep [0, 2π))."""
    flip = (signs < 0) & ~periodic
    return np.where(flip, -upper, lower), np.where(flip, -lower, upper)


def _limb(kind: str, side: str) -> LimbSpec:
    arm = kind == "arm"
    lower, upper = (ARM_LOWER, ARM_UPPER) if arm else (LEG_LOWER, LEG_UPPER)
    signs = ARM_MIRROR if arm else LEG_MIRROR
    periodic = ARM_PERIODIC if arm else LEG_PERIODIC
    if side == "right":
        lower, upper = _mirrored_box(lower, upper, signs, periodic)
    else:
        signs = np.ones_like(signs)
    x = {"arm": 0.2, "leg": 0.15}[kind] * (-1.0 if side == "left" else 1.0)
    # The oracle names sides from the viewer: the agent's left is its "R" side.
    joints = {
        ("arm", "left"): (3, 4, 5),
        ("arm", "right"): (6, 7, 8),
        ("leg", "left"): (10, 11, 12, 13),
        ("leg", "right"): (14, 15, 16, 17),
    }[kind, side]
    bones = {
        ("arm", "left"): (3, 4),
        ("arm", "right"): (6, 7),
        ("leg", "left"): (10, 11, 12),
        ("leg", "right"): (14, 15, 16),
    }[kind, side]
    return LimbSpec(
        name=f"{side}_{kind}",
        kind=kind,
        side=side,
        dof_names=tuple(f"{side}_{axis}" for axis in (ARM_AXES if arm else LEG_AXES)),
        lower=frozen(lower),
        upper=frozen(upper),
        periodic=frozen(periodic),
        mirror_signs=frozen(signs),
        root=frozen(np.array([x, 0.0, 0.0] if arm else [x, -0.6, 0.0])),
        oracle_joints=joints,
        oracle_bones=bones,
        segment_lengths=(0.30, 0.27) if arm else (0.44, 0.42, 0.20),
        point_names=("shoulder", "elbow", "wrist") if arm else ("hip", "knee", "heel", "toe"),
        joint_axes=ARM_JOINT_AXES if arm else LEG_JOINT_AXES,
        segment_directions=(DOWN, DOWN) if arm else (DOWN, DOWN, FORWARD),
        end_effector="wrist" if arm else "heel",
        neutral=frozen([0.0, 0.0, 0.0, 0.5] if arm else [0.0, 0.0, 0.0, 0.2, 0.0, 0.0]),
    )


LIMBS: dict[str, LimbSpec] = {
    spec.name: spec for spec in (_limb(k, s) for k in ("arm", "leg") for s in ("left", "right"))
}


def get_limb(name: str) -> LimbSpec:
    """Look a limb up by name, with a clear error naming the choices."""
    try:
        return LIMBS[name]
    except KeyError:
        raise ValueError(f"unknown limb {name!r}; choose one of {', '.join(LIMBS)}") from None
