"""A limb's pose from its segment directions, the inverse of kinematics.forward_kinematics on directions, and the
directions of a pose: what a URDF limb map (urdf.py) goes through. The Euler branch, the straight elbow or knee
and the singularity: docs/urdf.md.
"""

from __future__ import annotations

import numpy as np

from .kinematics import axis_rotation, forward_kinematics
from .limbs import FLEXION_DOF, LimbSpec, wrapped_angle

STRAIGHT = 1e-9  # |sin| of the elbow/knee angle below which the bend fixes no twist
SINGULAR = 1e-9  # cos of the shoulder/hip's middle Euler angle below which q1 and q3 turn about one axis


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of (N, 3) vectors (np.cross costs tens of microseconds on a few vectors)."""
    (a1, a2, a3), (b1, b2, b3) = a.T, b.T
    return np.stack([a2 * b3 - a3 * b2, a3 * b1 - a1 * b3, a1 * b2 - a2 * b1], axis=-1)


def normalised(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors along the last axis (a zero vector stays zero), and the norms."""
    norm = np.linalg.norm(v, axis=-1)
    return v / np.where(norm > 0, norm, 1.0)[..., None], norm


def chord_angle(chord: np.ndarray) -> np.ndarray:
    """The angle (rad) between two unit vectors from the length of their difference."""
    return 2.0 * np.arcsin(np.clip(chord / 2.0, 0.0, 1.0))


def coordinates(spec: LimbSpec, directions: np.ndarray) -> np.ndarray:
    """q (N, n_dof) whose segment directions (kinematics.forward_kinematics) are ``directions``.

    ``directions``: (N, n_segments, 3) in the body frame, root to tip: upper, lower and, for a leg, the foot
    (heel to toe); a leg given two holds its ankle at ``spec.neutral``. Elbow/knee flexion is the angle
    between the segments; the shoulder/hip from the upper direction and the bend plane, on the Euler branch
    that puts q3 inside the training box; q1, q2 wrapped into [0, 2π). Where the bend fixes no twist
    (straight or fully folded), a leg's foot fixes it (no eversion), else q3 = 0; at the Euler singularity
    (upper segment along the body's forward axis) q3 = 0. docs/urdf.md.
    """
    d, _ = normalised(np.asarray(directions, dtype=float))
    u, w = d[:, 0], d[:, 1]
    q = np.tile(np.asarray(spec.neutral, dtype=float), (len(d), 1))
    flexion_sign = spec.joint_axes[FLEXION_DOF].sign  # the elbow turns by Rx(q4), the knee by Rx(-q4)
    cos4 = np.clip(np.sum(u * w, axis=-1), -1.0, 1.0)
    bend, sin4 = normalised(w - cos4[:, None] * u)
    q[:, FLEXION_DOF] = np.arctan2(sin4, cos4)
    # w = cos q4 u - sign sin q4 r_z, with r_z the shoulder/hip frame's third axis and r_y = -u.
    r_z = -flexion_sign * bend
    known = sin4 > STRAIGHT
    if d.shape[1] == 3:
        heel_to_toe, across = normalised(d[:, 2] - np.sum(d[:, 2] * u, axis=-1)[:, None] * u)
        by_foot = ~known & (across > STRAIGHT)  # the foot points along -z of the shank frame, not everted
        r_z = np.where(by_foot[:, None], -np.where(cos4 < 0, -1.0, 1.0)[:, None] * heel_to_toe, r_z)
        known |= by_foot
    r_x = _cross(-u, r_z)
    horizontal = np.hypot(u[:, 0], u[:, 1])
    phi = np.arctan2(u[:, 0], -u[:, 1])
    theta = np.arctan2(-u[:, 2], horizontal)
    first = np.stack([np.cos(phi), np.sin(phi), np.zeros_like(phi)], axis=-1)  # Rz(phi) Rx(theta) e_x
    psi = np.where(known, np.arctan2(np.sum(first * r_z, -1), np.sum(first * r_x, -1)), 0.0)
    singular = horizontal < SINGULAR
    phi = np.where(singular, np.where(known, np.arctan2(r_x[:, 1], r_x[:, 0]), 0.0), phi)
    psi = np.where(singular, 0.0, psi)
    # Rz(phi) Rx(theta) Ry(psi) = Rz(phi + π) Rx(π - theta) Ry(psi ± π): the branch with q3 in the box.
    low, high = spec.lower[2], spec.upper[2]
    flip = (psi > high) | (psi < low)
    psi = np.where(psi > high, psi - np.pi, np.where(psi < low, psi + np.pi, psi))
    phi = np.where(flip, phi + np.pi, phi)
    theta = np.where(flip, np.pi - theta, theta)
    q[:, 0], q[:, 1], q[:, 2] = wrapped_angle(phi), wrapped_angle(-theta), psi
    if d.shape[1] == 3:
        shank = (
            axis_rotation(2, q[:, 0]) @ axis_rotation(0, -q[:, 1]) @ axis_rotation(1, q[:, 2])
            @ axis_rotation(0, flexion_sign * q[:, FLEXION_DOF])
        )  # fmt: skip
        foot = np.einsum("nji,nj->ni", shank, d[:, 2])  # heel to toe in the shank frame
        sole = np.hypot(foot[:, 1], foot[:, 2])
        q[:, 5] = np.arctan2(-foot[:, 0], sole)
        q[:, 4] = np.where(sole > SINGULAR, np.arctan2(foot[:, 1], -foot[:, 2]), 0.0)
    return q


def segment_directions(spec: LimbSpec, q: np.ndarray, jacobian: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Unit segment directions (N, n_segments, 3) of poses q in the body frame, and their derivative
    (N, n_segments, 3, n_dof): kinematics.forward_kinematics with unit lengths."""
    points, jac = forward_kinematics(spec, q, lengths=np.ones(len(spec.segment_lengths)), jacobian=jacobian)
    return np.diff(points, axis=1), (np.diff(jac, axis=1) if jacobian else None)
