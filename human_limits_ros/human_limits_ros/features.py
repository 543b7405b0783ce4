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
- ``fourier``: cos and sin of a fixed random Gaussian projection of the
  directions (random Fourier features; the projection ships with the weights).
  They let a small network place the oracle's sharp, 3-degree-binned boundary
  closer than the directions alone (measured: +0.6 points of accuracy at equal
  data), while C stays infinitely differentiable.
Names join with "+" to concatenate, e.g. ``angles+directions+fourier``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numba import njit

from .kinematics import chain_arrays, chain_kinematics
from .limbs import LIMBS, LimbSpec

FEATURE_SETS = ("angles", "directions", "angles+directions", "angles+directions+fourier")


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


def fourier_projection(spec: LimbSpec, count: int, scale: float, rng: np.random.Generator) -> np.ndarray:
    """A random Gaussian projection (3 * n_segments, count) of the directions for ``fourier`` features."""
    return rng.normal(scale=scale, size=(3 * len(spec.segment_directions), count))


@njit(cache=True, nogil=True)
def feature_kernel(qc, dofs, phases, use_angles, use_directions, projection, axes, signs, joint_points, offsets, pull):
    """Compiled features of canonical poses, and what their pullback needs (empty when not asked)."""
    n, n_dof = qc.shape
    points, point_jac = chain_kinematics(qc, axes, signs, joint_points, offsets, pull)
    n_dir, n_fourier = 3 * offsets.shape[0], projection.shape[1]
    n_angles = dofs.shape[0] if use_angles else 0
    size = n_angles + (n_dir if use_directions else 0) + 2 * n_fourier
    values = np.empty((n, size))
    keep = n if pull else 0
    angle_sin, fourier_cos = np.empty((keep, n_angles)), np.empty((keep, n_fourier))
    fourier_sin, direction_jac = np.empty((keep, n_fourier)), np.empty((keep, n_dir, n_dof))
    direction = np.empty(n_dir)
    for i in range(n):
        column = 0
        for j in range(n_angles):
            shifted = qc[i, dofs[j]] - phases[j]
            values[i, j] = np.cos(shifted)
            if pull:
                angle_sin[i, j] = np.sin(shifted)
        column = n_angles
        for k in range(n_dir):
            segment, axis = k // 3, k % 3
            direction[k] = points[i, segment + 1, axis] - points[i, segment, axis]
            if pull:
                for dof in range(n_dof):
                    direction_jac[i, k, dof] = point_jac[i, segment + 1, axis, dof] - point_jac[i, segment, axis, dof]
        if use_directions:
            values[i, column : column + n_dir] = direction
            column += n_dir
        for f in range(n_fourier):
            phase = 0.0
            for k in range(n_dir):
                phase += direction[k] * projection[k, f]
            c, s = np.cos(phase), np.sin(phase)
            values[i, column + f], values[i, column + n_fourier + f] = c, s
            if pull:
                fourier_cos[i, f], fourier_sin[i, f] = c, s
    return values, angle_sin, fourier_cos, fourier_sin, direction_jac


@njit(cache=True, nogil=True)
def pullback_kernel(grad, dofs, use_directions, projection, angle_sin, fourier_cos, fourier_sin, direction_jac):
    """dC/dq_canonical from dC/dF, through the stored feature derivatives."""
    n, n_dir, n_dof = direction_jac.shape
    n_angles, n_fourier = angle_sin.shape[1], projection.shape[1]
    grad_q = np.zeros((n, n_dof))
    grad_direction = np.empty(n_dir)
    for i in range(n):
        for j in range(n_angles):
            grad_q[i, dofs[j]] -= grad[i, j] * angle_sin[i, j]
        column = n_angles
        for k in range(n_dir):
            grad_direction[k] = grad[i, column + k] if use_directions else 0.0
        if use_directions:
            column += n_dir
        for f in range(n_fourier):
            through = grad[i, column + n_fourier + f] * fourier_cos[i, f] - grad[i, column + f] * fourier_sin[i, f]
            for k in range(n_dir):
                grad_direction[k] += through * projection[k, f]
        for k in range(n_dir):
            for dof in range(n_dof):
                grad_q[i, dof] += grad_direction[k] * direction_jac[i, k, dof]
    return grad_q


Pullback = Callable[[np.ndarray], np.ndarray]


class FeatureMap:
    """Features of one limb and feature set, built once; evaluates values and their pullback.

    The pullback maps dC/dF (N, k) to dC/dq (N, n_dof) without forming the
    (N, k, n_dof) Jacobian: back-propagation continued through the features.
    Both are compiled loops over poses, so a single pose costs microseconds.
    """

    def __init__(self, spec: LimbSpec, name: str, projection: np.ndarray | None = None) -> None:
        if name not in FEATURE_SETS:
            raise ValueError(f"unknown feature set {name!r}; choose one of {', '.join(FEATURE_SETS)}")
        parts = name.split("+")
        if ("fourier" in parts) != (projection is not None):
            need = "needs" if projection is None else "takes no"
            raise ValueError(f"feature set {name!r} {need} a fourier projection")
        self.spec, self.name = spec, name
        self.canonical = canonical_limb(spec)
        self.dofs, self.phases = _angle_layout(self.canonical)
        self.use_angles, self.use_directions = "angles" in parts, "directions" in parts
        self.chain = chain_arrays(self.canonical)
        n_directions = 3 * len(spec.segment_directions)
        self.projection = np.zeros((n_directions, 0)) if projection is None else np.asarray(projection, dtype=float)
        if self.projection.shape[0] != n_directions:
            raise ValueError(f"fourier projection must have {n_directions} rows, got {self.projection.shape}")
        self.size = len(self.dofs) * self.use_angles + n_directions * self.use_directions + 2 * self.projection.shape[1]

    @property
    def layout(self) -> tuple:
        """The arrays and flags the compiled kernels read, after the canonical poses."""
        chain = self.chain
        return (
            self.dofs,
            self.phases,
            self.use_angles,
            self.use_directions,
            self.projection,
            chain.axes,
            chain.signs,
            chain.points,
            chain.directions,
        )

    def __call__(self, q: np.ndarray, pullback: bool = False) -> tuple[np.ndarray, Pullback | None]:
        """Features (N, k) of poses q (N, n_dof) in the limb's own coordinates, and optionally the pullback."""
        values, *stored = feature_kernel(np.ascontiguousarray(q * self.spec.mirror_signs), *self.layout, pullback)
        if not pullback:
            return values, None

        def pull(grad: np.ndarray) -> np.ndarray:
            grad = np.ascontiguousarray(grad, dtype=float)
            grad_q = pullback_kernel(grad, self.dofs, self.use_directions, self.projection, *stored)
            return grad_q * self.spec.mirror_signs  # the mirror is diagonal

        return values, pull
