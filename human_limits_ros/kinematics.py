"""Forward kinematics of a limb, vectorised over poses, with the point Jacobians.

The chain is read from the limb table: each DOF rotates the current frame about
one of its axes, and each segment hangs from a joint along a fixed direction
of its parent frame. Points are in the limb frame (root at the origin); add
``spec.root`` for the body frame.
The coordinates and axes: docs/conventions.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from .limbs import LimbSpec


def axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """(N, 3, 3) right-handed rotations about x (0), y (1) or z (2)."""
    c, s = np.cos(angle), np.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    rot = np.zeros((*np.shape(angle), 3, 3))
    rot[..., axis, axis] = 1.0
    rot[..., i, i] = c
    rot[..., j, j] = c
    rot[..., i, j] = -s
    rot[..., j, i] = s
    return rot


def check_poses(spec: LimbSpec, q: np.ndarray) -> np.ndarray:
    """Validate a batch of poses: (N, n_dof) finite real numbers, as floats, else ValueError saying which."""
    if np.iscomplexobj(q):
        raise ValueError(f"{spec.name}: poses must be real numbers, got complex ones")
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != spec.n_dof:
        raise ValueError(
            f"{spec.name}: poses must have shape (N, {spec.n_dof}) ({', '.join(spec.dof_names)}), got {q.shape}"
        )
    bad = ~np.isfinite(q)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        kind = "NaN" if np.isnan(q[row, col]) else "inf"
        raise ValueError(
            f"{spec.name}: {int(bad.any(axis=1).sum())} pose(s) hold NaN or inf "
            f"(first: pose {row}, {spec.dof_names[col]} = {kind})"
        )
    return q


def checked_lengths(spec: LimbSpec, lengths: Sequence[float] | None) -> np.ndarray:
    """The limb's segment lengths (m; None: its defaults), or ValueError unless they are one positive, finite
    number per segment."""
    lengths = np.asarray(spec.segment_lengths if lengths is None else lengths, dtype=float)
    if lengths.shape != (len(spec.segment_directions),) or not np.all((lengths > 0) & np.isfinite(lengths)):
        raise ValueError(
            f"{spec.name}: need {len(spec.segment_directions)} positive, finite segment lengths, got {lengths}"
        )
    return lengths


@njit(cache=True, nogil=True)
def chain_kinematics(q, axes, signs, joint_points, offsets, jacobian):  # pragma: no cover - compiled
    """Compiled FK over poses: loops over the chain per pose, no temporaries per step."""
    n, n_dof = q.shape
    n_points = offsets.shape[0] + 1
    points = np.zeros((n, n_points, 3))
    jac = np.zeros((n, n_points, 3, n_dof if jacobian else 0))
    frame, rot, next_frame = np.empty((3, 3)), np.zeros((3, 3)), np.empty((3, 3))
    axis_world, origin = np.empty((n_dof, 3)), np.empty((n_dof, 3))
    for pose in range(n):
        frame[:] = 0.0
        for i in range(3):
            frame[i, i] = 1.0
        grown = 1
        for dof in range(n_dof + 1):
            target = joint_points[dof] if dof < n_dof else n_points - 1
            while grown <= target:
                for i in range(3):
                    step = 0.0
                    for j in range(3):
                        step += frame[i, j] * offsets[grown - 1, j]
                    points[pose, grown, i] = points[pose, grown - 1, i] + step
                grown += 1
            if dof == n_dof:
                break
            a = axes[dof]
            for i in range(3):
                axis_world[dof, i] = signs[dof] * frame[i, a]
                origin[dof, i] = points[pose, joint_points[dof], i]
            angle = signs[dof] * q[pose, dof]
            c, s = np.cos(angle), np.sin(angle)
            b, d = (a + 1) % 3, (a + 2) % 3
            rot[:] = 0.0
            rot[a, a], rot[b, b], rot[d, d], rot[b, d], rot[d, b] = 1.0, c, c, -s, s
            for i in range(3):
                for j in range(3):
                    next_frame[i, j] = frame[i, 0] * rot[0, j] + frame[i, 1] * rot[1, j] + frame[i, 2] * rot[2, j]
            frame[:] = next_frame
        if jacobian:
            for dof in range(n_dof):
                w = axis_world[dof]
                for k in range(joint_points[dof] + 1, n_points):
                    r0 = points[pose, k, 0] - origin[dof, 0]
                    r1 = points[pose, k, 1] - origin[dof, 1]
                    r2 = points[pose, k, 2] - origin[dof, 2]
                    jac[pose, k, 0, dof] = w[1] * r2 - w[2] * r1
                    jac[pose, k, 1, dof] = w[2] * r0 - w[0] * r2
                    jac[pose, k, 2, dof] = w[0] * r1 - w[1] * r0
    return points, jac


def forward_kinematics(
    spec: LimbSpec, q: np.ndarray, lengths: Sequence[float] | None = None, jacobian: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """Points (N, n_points, 3) in the limb frame, and optionally dpoints/dq (N, n_points, 3, n_dof).

    Points are ordered as ``spec.point_names`` (root first). The Jacobian column
    of DOF j at point k is axis_j x (p_k - joint_j) for points beyond the joint.
    """
    chain = chain_arrays(spec)
    offsets = chain.directions * checked_lengths(spec, lengths)[:, None]
    q = np.ascontiguousarray(check_poses(spec, q))  # the compiled chain reads n_dof columns of its axes
    points, jac = chain_kinematics(q, chain.axes, chain.signs, chain.points, offsets, jacobian)
    return points, (jac if jacobian else None)


@dataclass(frozen=True)
class ChainArrays:
    axes: np.ndarray
    signs: np.ndarray
    points: np.ndarray
    directions: np.ndarray


_CHAINS: dict[str, ChainArrays] = {}


def chain_arrays(spec: LimbSpec) -> ChainArrays:
    """The limb table's chain as the flat arrays the compiled loop reads (built once per limb)."""
    if spec.name not in _CHAINS:
        _CHAINS[spec.name] = _build_chain_arrays(spec)
    return _CHAINS[spec.name]


def _build_chain_arrays(spec: LimbSpec) -> ChainArrays:
    return ChainArrays(
        axes=np.array([joint.axis for joint in spec.joint_axes], dtype=np.int64),
        signs=np.array([joint.sign for joint in spec.joint_axes]),
        points=np.array([joint.point for joint in spec.joint_axes], dtype=np.int64),
        directions=np.array(spec.segment_directions, dtype=float),
    )
