"""The DART skeleton of one limb: a torso welded to the world, joints that reproduce ``kinematics``
exactly (Euler z-x-y shoulders and hips through a frame permutation) and segment inertias after de Leva
(1996). Why the permutation and which dartpy calls it relies on: docs/dartpy.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import dartpy as dart
import numpy as np

from .limbs import LimbSpec

# The frame permutation of docs/dartpy.md: P Rx(a) Ry(b) Rz(c) P^T = Rz(a) Rx(b) Ry(c).
EULER_PERMUTATION = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])

BODY_MASS = 73.0  # kg, de Leva's male reference subject


@dataclass(frozen=True)
class Segment:
    """De Leva (1996) Table 4, males: mass share, CoM and radii of gyration as fractions of length."""

    mass_fraction: float
    com_fraction: float  # from the proximal joint along the segment
    gyration_sagittal: float  # about the antero-posterior axis
    gyration_transverse: float  # about the medio-lateral axis (flexion)
    gyration_longitudinal: float


UPPER_ARM = Segment(0.0271, 0.5772, 0.285, 0.269, 0.158)
FOREARM = Segment(0.0162, 0.4574, 0.276, 0.265, 0.121)
HAND = Segment(0.0061, 0.7900, 0.628, 0.513, 0.401)  # wrist to 3rd metacarpale
HAND_LENGTH = 0.0862  # m, de Leva's male hand (wrist joint centre to MET3)
THIGH = Segment(0.1416, 0.4095, 0.329, 0.329, 0.149)
SHANK = Segment(0.0433, 0.4459, 0.255, 0.249, 0.103)
FOOT = Segment(0.0137, 0.4415, 0.257, 0.245, 0.124)  # heel to toe tip
SEGMENTS = {"arm": (UPPER_ARM, FOREARM), "leg": (THIGH, SHANK, FOOT)}


def isometry(rotation: np.ndarray, translation: Sequence[float]) -> dart.math.Isometry3:
    transform = dart.math.Isometry3()
    transform.set_rotation(np.asarray(rotation, dtype=float))
    transform.set_translation(np.asarray(translation, dtype=float))
    return transform


def segment_inertia(segment: Segment, length: float, direction: np.ndarray, body_mass: float) -> dart.dynamics.Inertia:
    """Mass, CoM and principal moments of one segment in its body frame (long axis = ``direction``)."""
    mass = segment.mass_fraction * body_mass
    long_axis = int(np.argmax(np.abs(direction)))
    moments = np.empty(3)
    moments[0] = mass * (segment.gyration_transverse * length) ** 2  # x: medio-lateral
    other = 3 - long_axis  # y or z, whichever is not the long axis (x never is)
    moments[long_axis] = mass * (segment.gyration_longitudinal * length) ** 2
    moments[other] = mass * (segment.gyration_sagittal * length) ** 2
    return dart.dynamics.Inertia(mass, segment.com_fraction * length * direction, np.diag(moments))


class Skeleton(NamedTuple):
    skeleton: dart.dynamics.Skeleton
    bodies: tuple  # limb bodies, root to tip, each with its origin at its proximal joint
    limited_joints: tuple  # joints with a bounded DOF: DART's position limits hold the box
    tip_offset: np.ndarray  # the last point in the last body's frame
    dart_signs: np.ndarray  # q_dart = dart_signs * q


def build_skeleton(spec: LimbSpec, lengths: np.ndarray, damping: np.ndarray, body_mass: float) -> Skeleton:
    """Torso welded to the world, then one joint per point of the limb table with its DOFs."""
    skeleton = dart.dynamics.Skeleton(spec.name)
    _, torso = skeleton.createWeldJointAndBodyNodePair(None)
    torso.setName("torso")
    dart_signs = np.ones(spec.n_dof)
    parent, offset, bodies, limited = torso, np.asarray(spec.root, dtype=float), [], []
    directions = np.asarray(spec.segment_directions, dtype=float)
    for point, segment in enumerate(SEGMENTS[spec.kind]):
        dofs = [i for i, axis in enumerate(spec.joint_axes) if axis.point == point]
        unit = [np.eye(3)[spec.joint_axes[i].axis] * spec.joint_axes[i].sign for i in dofs]
        if len(dofs) == 3:  # shoulder/hip: Euler z-x-y through the permutation; DART holds sign * q
            joint, body = skeleton.createEulerJointAndBodyNodePair(parent)
            joint.setTransformFromParentBodyNode(isometry(EULER_PERMUTATION, offset))
            joint.setTransformFromChildBodyNode(isometry(EULER_PERMUTATION, np.zeros(3)))
            dart_signs[dofs] = [spec.joint_axes[i].sign for i in dofs]
        elif len(dofs) == 2:
            joint, body = skeleton.createUniversalJointAndBodyNodePair(parent)
            joint.setAxis1(unit[0])
            joint.setAxis2(unit[1])
            joint.setTransformFromParentBodyNode(isometry(np.eye(3), offset))
        else:
            joint, body = skeleton.createRevoluteJointAndBodyNodePair(parent)
            joint.setAxis(unit[0])
            joint.setTransformFromParentBodyNode(isometry(np.eye(3), offset))
        joint.setName(spec.point_names[point])
        body.setName(f"{spec.name}_segment_{point}")
        body.setInertia(segment_inertia(segment, lengths[point], directions[point], body_mass))
        for k, dof in enumerate(dofs):
            joint.setDofName(k, spec.dof_names[dof])
            joint.setDampingCoefficient(k, damping[dof])
            if not spec.periodic[dof]:
                low, high = sorted((dart_signs[dof] * spec.lower[dof], dart_signs[dof] * spec.upper[dof]))
                joint.setPositionLowerLimit(k, low)
                joint.setPositionUpperLimit(k, high)
        if any(not spec.periodic[dof] for dof in dofs):
            limited.append(joint)
        parent, offset = body, lengths[point] * directions[point]
        bodies.append(body)
    if spec.kind == "arm":  # the hand rides rigidly on the forearm, beyond the wrist
        weld, hand = skeleton.createWeldJointAndBodyNodePair(parent)
        weld.setTransformFromParentBodyNode(isometry(np.eye(3), offset))
        hand.setName(f"{spec.name}_hand")
        hand.setInertia(segment_inertia(HAND, HAND_LENGTH, directions[-1], body_mass))
    return Skeleton(skeleton, tuple(bodies), tuple(limited), offset, dart_signs)
