"""Network inputs computed from joint angles, with their exact Jacobians.

Features are taken in canonical (left-limb) coordinates, so a right limb's
pose and its mirror image on the left give the same features: one network
input layout per limb kind, and a left network can be evaluated on a right
limb as its mirror image.

Feature sets:
- ``angles``: the paper's encoding. Full-circle DOFs as (cos q, sin q);
  bounded DOFs, whose box spans at most pi, as cos(q - lower), one-to-one there.
- ``directions``: the unit segment directions in the body frame. The oracle
  judges joint positions only, so its labels are a function of these vectors.
- ``local``: for each segment and its parent, the child's direction in a frame
  built on the parent like the oracle's local frame (the parent direction and a
  reference direction: the shoulder/hip line, or the grandparent segment),
  written without normalisation so it stays smooth everywhere:
  (d_p . d_c, r . (d_p x d_c), -r . d_c + (r . d_p)(d_p . d_c)). The oracle
  judges a child bone by its direction in that frame, so these are nearly its
  own coordinates.
Names join with "+" to concatenate, e.g. ``angles+directions+local``.
"""

from __future__ import annotations

import numpy as np

from .kinematics import forward_kinematics
from .limbs import LIMBS, LimbSpec

FEATURE_SETS = ("angles", "directions", "angles+directions", "angles+directions+local")
BODY_LINE = np.array([-1.0, 0.0, 0.0])  # the shoulder/hip line the oracle's torso frame starts from


def canonical_limb(spec: LimbSpec) -> LimbSpec:
    """The left limb of the same kind, whose coordinates the features read."""
    return LIMBS[f"left_{spec.kind}"]


def _angle_layout(spec: LimbSpec) -> tuple[np.ndarray, np.ndarray]:
    """Per angle feature: the DOF it reads and the phase, as cos(q[dof] - phase)."""
    dofs, phases = [], []
    for dof in range(spec.n_dof):
        if spec.periodic[dof]:
            dofs += [dof, dof]
            phases += [0.0, np.pi / 2.0]  # cos q, sin q
        else:
            dofs.append(dof)
            phases.append(spec.lower[dof])
    return np.array(dofs), np.array(phases)


_ANGLE_LAYOUTS = {kind: _angle_layout(LIMBS[f"left_{kind}"]) for kind in ("arm", "leg")}


def _angle_features(spec: LimbSpec, q: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
    dofs, phases = _ANGLE_LAYOUTS[spec.kind]
    shifted = q[:, dofs] - phases
    values = np.cos(shifted)
    if not jacobian:
        return values, None
    jac = np.zeros((*values.shape, spec.n_dof))
    jac[:, np.arange(len(dofs)), dofs] = -np.sin(shifted)
    return values, jac


def _direction_features(spec: LimbSpec, q: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
    points, point_jac = forward_kinematics(spec, q, lengths=np.ones(len(spec.segment_directions)), jacobian=jacobian)
    n = q.shape[0]
    values = np.diff(points, axis=1).reshape(n, -1)
    if not jacobian:
        return values, None
    return values, np.diff(point_jac, axis=1).reshape(n, -1, spec.n_dof)


def _local_features(spec: LimbSpec, q: np.ndarray, jacobian: bool) -> tuple[np.ndarray, np.ndarray | None]:
    points, point_jac = forward_kinematics(spec, q, lengths=np.ones(len(spec.segment_directions)), jacobian=True)
    d = np.diff(points, axis=1)  # (N, S, 3) unit directions
    dd = np.moveaxis(np.diff(point_jac, axis=1), -1, 2)  # (N, S, n_dof, 3)
    len(q)
    values, grads = [], []
    for child in range(1, d.shape[1]):
        parent = child - 1
        dp, dc, ddp, ddc = d[:, parent], d[:, child], dd[:, parent], dd[:, child]
        if parent == 0:
            r, dr = np.broadcast_to(BODY_LINE, dp.shape), np.zeros_like(ddp)
        else:
            r, dr = -d[:, parent - 1], -dd[:, parent - 1]
        cos = np.sum(dp * dc, -1)
        normal = np.cross(dp, dc)
        r_dp = np.sum(r * dp, -1)
        values += [cos, np.sum(r * normal, -1), -np.sum(r * dc, -1) + r_dp * cos]
        if jacobian:
            d_cos = np.einsum("nji,ni->nj", ddp, dc) + np.einsum("ni,nji->nj", dp, ddc)
            d_normal = np.cross(ddp, dc[:, None]) + np.cross(dp[:, None], ddc)
            d_r_dp = np.einsum("nji,ni->nj", dr, dp) + np.einsum("ni,nji->nj", r, ddp)
            grads += [
                d_cos,
                np.einsum("nji,ni->nj", dr, normal) + np.einsum("ni,nji->nj", r, d_normal),
                -np.einsum("nji,ni->nj", dr, dc)
                - np.einsum("ni,nji->nj", r, ddc)
                + d_r_dp * cos[:, None]
                + r_dp[:, None] * d_cos,
            ]
    stacked = np.stack(values, axis=1)
    return stacked, (np.stack(grads, axis=1) if jacobian else None)


def feature_count(spec: LimbSpec, name: str) -> int:
    return compute_features(spec, np.zeros((1, spec.n_dof)) + spec.lower, name)[0].shape[1]


def compute_features(
    spec: LimbSpec, q: np.ndarray, name: str, jacobian: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """Features (N, k) of poses q (N, n_dof) in the limb's own coordinates, and dF/dq (N, k, n_dof)."""
    if name not in FEATURE_SETS:
        raise ValueError(f"unknown feature set {name!r}; choose one of {', '.join(FEATURE_SETS)}")
    canonical = canonical_limb(spec)
    qc = spec.to_canonical(q)
    parts = [
        part(canonical, qc, jacobian)
        for key, part in (("angles", _angle_features), ("directions", _direction_features), ("local", _local_features))
        if key in name.split("+")
    ]
    values = np.concatenate([p[0] for p in parts], axis=1)
    if not jacobian:
        return values, None
    # dF/dq = dF/dq_canonical * dq_canonical/dq, and the mirror is diagonal.
    return values, np.concatenate([p[1] for p in parts], axis=1) * spec.mirror_signs
