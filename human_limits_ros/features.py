"""Network inputs computed from joint angles, with their exact Jacobians, as compiled loops over poses.

Features are taken in canonical (left-limb) coordinates, so a right pose and its mirror image on the
left give the same features. Feature sets, joined by "+" (e.g. ``angles+directions+fourier+bins``):
``angles`` (the paper's encoding), ``directions`` (the unit segment directions, which the oracle's
labels are a function of), ``frames`` (the second bone in the oracle's local frame), ``fourier``
(random Fourier features of the directions), ``bins`` (a learned B-spline table over the first
bone's oracle bin), ``bins2`` (one over the second bone's) and ``planes`` (linear functions of the
second bone's local direction whose coefficients the ``bins`` table holds, as the oracle's plane and box
tests are; ``planes2`` likewise of the third bone's, from the ``bins2`` table), last. What each is, and
why: docs/features.md.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from numba import njit

from .compiled_math import sincos
from .kinematics import chain_arrays, chain_kinematics
from .limbs import LIMBS, LimbSpec

FEATURE_SETS = (
    "angles",
    "directions",
    "angles+directions",
    "angles+directions+fourier",
    "angles+directions+frames",
    "angles+directions+frames+fourier",
    "angles+directions+fourier+bins",
    "angles+directions+frames+fourier+bins+bins2",
    "angles+directions+fourier+bins+planes",
    "angles+directions+frames+fourier+bins+bins2+planes",
    "angles+directions+frames+fourier+bins+bins2+planes+planes2",
)
# The oracle's frame axis cross(reference, u) / |...| becomes cross(...) / sqrt(|...|^2 + softening^2).
FRAME_SOFTENING = 0.5
BIN_CHANNELS = 8  # values per bin of a ``bins`` table (measured at 300k per category: 16 gave no more)
# ``planes``: linear functions a . d + b of the second bone's local direction d, (a, b) read from the last
# 4 * PLANES channels of the ``bins`` table (the oracle tests a conditioned bone by one plane and four box edges)
PLANES = 6


def oracle_fixed_vector(spec: LimbSpec, bin_frame: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(3,) the oracle's vector a that frames the third bone (planes2), from the bins' frame and the reference
    (reference = torso frame times a); for a right limb its second component turned, as the mirror turns the
    second bone's frame's second axis (features in canonical coordinates)."""
    fixed = -np.asarray(bin_frame) @ np.asarray(reference)
    return fixed * np.array([1.0, -1.0, 1.0]) if spec.side == "right" else fixed


def uses_frame_reference(feature_set: str) -> bool:
    """Whether a feature set frames the second bone by the oracle's reference vector (``PosePrior.frame_reference``)."""
    return bool({"frames", "bins2", "planes"} & set(feature_set.split("+")))


def empty_bin_table() -> np.ndarray:
    """The (rows, columns, channels) table of a feature set without ``bins``: no channels."""
    return np.zeros((1, 2, 0))


def canonical_limb(spec: LimbSpec) -> LimbSpec:
    """The left limb of the same kind, whose coordinates the features read."""
    return LIMBS[f"left_{spec.kind}"]


def angle_layout(spec: LimbSpec) -> tuple[np.ndarray, np.ndarray]:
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


# 3-vectors as tuples: they live in registers, where arrays would each be a heap allocation (about 200 a leg
# pose, a third of its features' time). Each helper does numpy's elementwise arithmetic, in its order.
@njit(cache=True, nogil=True, error_model="numpy")
def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True, nogil=True, error_model="numpy")
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True, nogil=True, error_model="numpy")
def _scaled(a, factor):
    return (a[0] * factor, a[1] * factor, a[2] * factor)


@njit(cache=True, nogil=True, error_model="numpy")
def _plus(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(cache=True, nogil=True, error_model="numpy")
def _minus(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit(cache=True, nogil=True, error_model="numpy")
def _bone(direction, first):
    """The oracle's bone vector (child to parent) of the segment direction at ``first``: -direction."""
    return (-direction[first], -direction[first + 1], -direction[first + 2])


@njit(cache=True, nogil=True, error_model="numpy")
def _bone_derivative(direction_jac, first, dof):
    """d/dq[dof] of ``_bone(direction, first)``."""
    return (-direction_jac[first, dof], -direction_jac[first + 1, dof], -direction_jac[first + 2, dof])


@njit(cache=True, nogil=True, error_model="numpy")
def _normalised_derivative(c, dc, scale):
    """d(c scale) with scale = 1 / |c| (or its softened form): dc scale - c (c . dc) scale^3."""
    return _minus(_scaled(dc, scale), _scaled(c, _dot(c, dc) * scale**3))


@njit(cache=True, nogil=True, error_model="numpy")
def _oracle_frame(direction, direction_jac, reference, softening, out, out_jac, pull):
    """The ``frames`` features of one pose: the second bone in the oracle's frame, with d/dq when ``pull``.

    The oracle's bone vectors run child to parent: b = -direction. The frame is [u, v, u x v] with u
    the first bone's vector and v = soft-normalised (reference x u).
    """
    u, b = _bone(direction, 0), _bone(direction, 3)
    c = _cross(reference, u)
    scale = 1.0 / np.sqrt(_dot(c, c) + softening * softening)
    v = _scaled(c, scale)
    w = _cross(u, v)
    out[0], out[1], out[2] = _dot(u, b), _dot(v, b), _dot(w, b)
    if not pull:
        return
    for dof in range(direction_jac.shape[1]):
        du, db = _bone_derivative(direction_jac, 0, dof), _bone_derivative(direction_jac, 3, dof)
        dc = _cross(reference, du)
        dv = _normalised_derivative(c, dc, scale)
        dw = _plus(_cross(du, v), _cross(u, dv))
        out_jac[0, dof] = _dot(b, du) + _dot(u, db)
        out_jac[1, dof] = _dot(b, dv) + _dot(v, db)
        out_jac[2, dof] = _dot(b, dw) + _dot(w, db)


@njit(cache=True, nogil=True, error_model="numpy")
def _second_bone(direction, direction_jac, reference, out, out_jac, pull):
    """The second bone in the oracle's exact frame built from the first (b = -direction, u the first bone's
    vector, v = (reference x u) / |reference x u|) into ``out``, with d/dq into ``out_jac`` when ``pull``;
    returns s^2 = |reference x u|^2 and its d/dq. The caller weighs by s^2, which vanishes where the frame is
    undefined (u along the reference); there, exactly, the vector and its derivative are left zero."""
    u, b = _bone(direction, 0), _bone(direction, 3)
    c = _cross(reference, u)
    s2 = _dot(c, c)
    out[:] = 0.0
    out_jac[:] = 0.0
    if s2 < 1e-24:
        return s2, np.zeros(direction_jac.shape[1])
    scale = 1.0 / np.sqrt(s2)
    v = _scaled(c, scale)
    w = _cross(u, v)
    out[0], out[1], out[2] = _dot(u, b), _dot(v, b), _dot(w, b)
    s2_jac = np.zeros(direction_jac.shape[1])
    if not pull:
        return s2, s2_jac
    for dof in range(direction_jac.shape[1]):
        du, db = _bone_derivative(direction_jac, 0, dof), _bone_derivative(direction_jac, 3, dof)
        dc = _cross(reference, du)
        s2_jac[dof] = 2.0 * _dot(c, dc)
        dv = _normalised_derivative(c, dc, scale)
        dw = _plus(_cross(du, v), _cross(u, dv))
        out_jac[0, dof] = _dot(b, du) + _dot(u, db)
        out_jac[1, dof] = _dot(b, dv) + _dot(v, db)
        out_jac[2, dof] = _dot(b, dw) + _dot(w, db)
    return s2, s2_jac


@njit(cache=True, nogil=True, error_model="numpy")
def _third_bone(direction, direction_jac, reference, fixed, out, out_jac, pull):
    """The third bone in the oracle's frame built from the second (u its vector, a = the second bone's frame
    times ``fixed``, v = (a x u) / |a x u|, w = u x v) into ``out``, with d/dq into ``out_jac`` when ``pull``;
    returns the weight s1^2 s^2 (s1^2 = |reference x first bone|^2, s^2 = |a x u|^2) and its d/dq, which
    vanishes where either frame is undefined; there the vector and its derivative are left zero."""
    n_dof = direction_jac.shape[1]
    u1, u, b = _bone(direction, 0), _bone(direction, 3), _bone(direction, 6)
    c1 = _cross(reference, u1)
    s1 = _dot(c1, c1)
    out[:] = 0.0
    out_jac[:] = 0.0
    weight_jac = np.zeros(n_dof)
    if s1 < 1e-24:
        return 0.0, weight_jac
    scale1 = 1.0 / np.sqrt(s1)
    v1 = _scaled(c1, scale1)
    w1 = _cross(u1, v1)
    a = _plus(_plus(_scaled(u1, fixed[0]), _scaled(v1, fixed[1])), _scaled(w1, fixed[2]))
    c = _cross(a, u)
    s = _dot(c, c)
    if s < 1e-24:
        return 0.0, weight_jac
    scale = 1.0 / np.sqrt(s)
    v = _scaled(c, scale)
    w = _cross(u, v)
    out[0], out[1], out[2] = _dot(u, b), _dot(v, b), _dot(w, b)
    if not pull:
        return s1 * s, weight_jac
    for dof in range(n_dof):
        du1, du = _bone_derivative(direction_jac, 0, dof), _bone_derivative(direction_jac, 3, dof)
        db = _bone_derivative(direction_jac, 6, dof)
        dc1 = _cross(reference, du1)
        dv1 = _normalised_derivative(c1, dc1, scale1)
        dw1 = _plus(_cross(du1, v1), _cross(u1, dv1))
        da = _plus(_plus(_scaled(du1, fixed[0]), _scaled(dv1, fixed[1])), _scaled(dw1, fixed[2]))
        dc = _plus(_cross(da, u), _cross(a, du))
        dv = _normalised_derivative(c, dc, scale)
        dw = _plus(_cross(du, v), _cross(u, dv))
        out_jac[0, dof] = _dot(b, du) + _dot(u, db)
        out_jac[1, dof] = _dot(b, dv) + _dot(v, db)
        out_jac[2, dof] = _dot(b, dw) + _dot(w, db)
        weight_jac[dof] = 2.0 * _dot(c1, dc1) * s + s1 * 2.0 * _dot(c, dc)
    return s1 * s, weight_jac


@njit(cache=True, nogil=True, error_model="numpy")
def _plane_features(coefficients, coefficient_jac, first, bone, bone_jac, weight, weight_jac, count, out, out_jac,
                    pull):  # fmt: skip
    """``planes`` features of one pose: weight (a . d + b) per plane, (a, b) the channels first + 4k, ... of a bin
    lookup (``coefficients``, d/dq ``coefficient_jac``), d the bone's local direction; d/dq when ``pull``."""
    for k in range(count):
        at = first + 4 * k
        linear = coefficients[at + 3]
        for m in range(3):
            linear += coefficients[at + m] * bone[m]
        out[k] = weight * linear
        if pull:
            for dof in range(bone_jac.shape[1]):
                slope = coefficient_jac[at + 3, dof]
                for m in range(3):
                    slope += coefficient_jac[at + m, dof] * bone[m] + coefficients[at + m] * bone_jac[m, dof]
                out_jac[k, dof] = weight_jac[dof] * linear + weight * slope


@njit(cache=True, nogil=True, error_model="numpy")
def _spline_weights(position):
    """Quadratic B-spline weights of the three knots nearest ``position`` (knots at integers), their
    derivatives, and the middle knot."""
    middle = np.floor(position + 0.5)
    t = position - middle
    weights = (0.5 * (0.5 - t) ** 2, 0.75 - t * t, 0.5 * (0.5 + t) ** 2)
    slopes = (t - 0.5, -2.0 * t, t + 0.5)
    return weights, slopes, int(middle)


@njit(cache=True, nogil=True, error_model="numpy")
def _bin_features(direction, direction_jac, bin_frame, table, out, out_jac, pull):
    """The ``bins`` features of one pose: cos^2(elevation) times the table's B-spline at the first bone's
    (azimuth, elevation) in the oracle's torso frame, with d/dq when ``pull``.

    Knots sit at the bin centres, periodic in azimuth and clamped in elevation. With b the unit bone in the
    oracle's frame and r = cos(elevation) = |b_xy|, r^2 d(azimuth) and r^2 d(elevation) have no 1/r left:
    the gradient stays bounded at the poles, where the features vanish."""
    rows, columns, channels = table.shape
    width = 2.0 * np.pi / columns
    b, db = np.zeros(3), np.zeros(3)
    for k in range(3):
        for m in range(3):
            b[k] += bin_frame[k, m] * direction[m]
    r2 = b[0] * b[0] + b[1] * b[1]
    r = np.sqrt(r2)
    azimuth, elevation = np.arctan2(b[1], b[0]), np.arctan2(b[2], r)
    wa, sa, ia = _spline_weights((azimuth + np.pi) / width - 0.5)
    we, se, ie = _spline_weights((elevation + 0.5 * np.pi) / width - 0.5)
    spline = np.zeros(channels)
    d_azimuth, d_elevation = np.zeros(channels), np.zeros(channels)
    for e in range(3):
        row = min(max(ie + e - 1, 0), rows - 1)
        for a in range(3):
            column = (ia + a - 1) % columns
            for c in range(channels):
                value = table[row, column, c]
                spline[c] += wa[a] * we[e] * value
                d_azimuth[c] += sa[a] * we[e] * value / width
                d_elevation[c] += wa[a] * se[e] * value / width
    for c in range(channels):
        out[c] = r2 * spline[c]
    if not pull:
        return
    for dof in range(direction_jac.shape[1]):
        for k in range(3):
            db[k] = 0.0
            for m in range(3):
                db[k] += bin_frame[k, m] * direction_jac[m, dof]
        radial = b[0] * db[0] + b[1] * db[1]  # r dr
        dr2 = 2.0 * radial
        r2_azimuth = b[0] * db[1] - b[1] * db[0]  # r^2 d(azimuth)
        r2_elevation = r2 * (r * db[2]) - b[2] * r * radial  # r^2 d(elevation), |b| = 1
        for c in range(channels):
            out_jac[c, dof] = dr2 * spline[c] + d_azimuth[c] * r2_azimuth + d_elevation[c] * r2_elevation


@njit(cache=True, nogil=True, error_model="numpy")
def feature_kernel(qc, layout, pull):
    """Compiled features of canonical poses (N, n_dof) and, as a tuple, what their pullback needs (empty when
    not asked)."""
    dofs, phases, projection, bin_table = layout.dofs, layout.phases, layout.projection, layout.bin_table
    offsets = layout.offsets
    n, n_dof = qc.shape
    points, point_jac = chain_kinematics(qc, layout.axes, layout.signs, layout.joint_points, offsets, pull)
    n_dir, n_fourier = 3 * offsets.shape[0], projection.shape[1]
    n_angles = dofs.shape[0] if layout.use_angles else 0
    n_frames = 3 if layout.use_frames else 0
    n_planes, n_planes2 = layout.plane_count, layout.plane_count2
    n_table, n_table2 = bin_table.shape[2], layout.bin_table2.shape[2]
    n_bins, n_bins2 = n_table - 4 * n_planes, n_table2 - 4 * n_planes2
    n_fixed = n_angles + (n_dir if layout.use_directions else 0) + n_frames + 2 * n_fourier
    size = n_fixed + n_bins + n_bins2 + n_planes + n_planes2
    values = np.empty((n, size))
    keep = n if pull else 0
    angle_sin, fourier_cos = np.empty((keep, n_angles)), np.empty((keep, n_fourier))
    fourier_sin, direction_jac = np.empty((keep, n_fourier)), np.empty((keep, n_dir, n_dof))
    frame_jac, bin_jac = np.empty((keep, n_frames, n_dof)), np.empty((keep, n_bins, n_dof))
    bin2_jac, plane_jac = np.empty((keep, n_bins2, n_dof)), np.empty((keep, n_planes + n_planes2, n_dof))
    second, second_jac = np.zeros(3), np.zeros((3, n_dof))
    third, third_jac = np.zeros(3), np.zeros((3, n_dof))
    s2, s2_jac = 0.0, np.zeros(n_dof)
    bins2, one_bin2_jac = np.empty(n_table2), np.empty((n_table2, n_dof))
    planes, one_plane_jac = np.empty(n_planes + n_planes2), np.empty((n_planes + n_planes2, n_dof))
    identity = np.eye(3)
    direction = np.empty(n_dir)
    one_direction_jac = np.zeros((n_dir, n_dof))
    frames, one_frame_jac = np.empty(n_frames), np.empty((n_frames, n_dof))
    bins, one_bin_jac = np.empty(n_table), np.empty((n_table, n_dof))
    for i in range(n):
        column = 0
        for j in range(n_angles):
            shifted = qc[i, dofs[j]] - phases[j]  # any finite angle, a pose outside the box too: libm's reduction
            values[i, j] = np.cos(shifted)
            if pull:
                angle_sin[i, j] = np.sin(shifted)
        column = n_angles
        for k in range(n_dir):
            segment, axis = k // 3, k % 3
            direction[k] = points[i, segment + 1, axis] - points[i, segment, axis]
            if pull:
                for dof in range(n_dof):
                    one_direction_jac[k, dof] = point_jac[i, segment + 1, axis, dof] - point_jac[i, segment, axis, dof]
        if pull:
            direction_jac[i] = one_direction_jac
        if layout.use_directions:
            values[i, column : column + n_dir] = direction
            column += n_dir
        if layout.use_frames:
            _oracle_frame(direction, one_direction_jac, layout.reference, layout.softening, frames, one_frame_jac,
                          pull)  # fmt: skip
            values[i, column : column + n_frames] = frames
            if pull:
                frame_jac[i] = one_frame_jac
            column += n_frames
        for f in range(n_fourier):
            phase = 0.0
            for k in range(n_dir):
                phase += direction[k] * projection[k, f]
            s, c = sincos(phase)  # |phase| <= 35 rad: the directions are unit vectors
            values[i, column + f], values[i, column + n_fourier + f] = c, s
            if pull:
                fourier_cos[i, f], fourier_sin[i, f] = c, s
        column += 2 * n_fourier
        if n_table:
            _bin_features(direction, one_direction_jac, layout.bin_frame, bin_table, bins, one_bin_jac, pull)
            values[i, column : column + n_bins] = bins[:n_bins]
            if pull:
                bin_jac[i] = one_bin_jac[:n_bins]
            column += n_bins
        if n_table2 or n_planes:
            s2, s2_jac = _second_bone(direction, one_direction_jac, layout.reference, second, second_jac, pull)
        if n_table2:
            _bin_features(second, second_jac, identity, layout.bin_table2, bins2, one_bin2_jac, pull)
            for k in range(n_bins2):
                values[i, column + k] = s2 * bins2[k]
                if pull:
                    for dof in range(n_dof):
                        bin2_jac[i, k, dof] = s2_jac[dof] * bins2[k] + s2 * one_bin2_jac[k, dof]
            column += n_bins2
        if n_planes:
            _plane_features(bins, one_bin_jac, n_bins, second, second_jac, s2, s2_jac, n_planes, planes,
                            one_plane_jac, pull)  # fmt: skip
        if n_planes2:
            weight, weight_jac = _third_bone(direction, one_direction_jac, layout.reference, layout.fixed, third,
                                             third_jac, pull)  # fmt: skip
            _plane_features(bins2, one_bin2_jac, n_bins2, third, third_jac, weight, weight_jac, n_planes2,
                            planes[n_planes:], one_plane_jac[n_planes:], pull)  # fmt: skip
        values[i, column : column + n_planes + n_planes2] = planes
        if pull:
            plane_jac[i] = one_plane_jac
    return values, (angle_sin, fourier_cos, fourier_sin, direction_jac, frame_jac, bin_jac, bin2_jac, plane_jac)


@njit(cache=True, nogil=True, error_model="numpy")
def pullback_kernel(grad, layout, stored):
    """dC/dq_canonical from dC/dF (N, k), through the feature derivatives ``stored`` by feature_kernel."""
    angle_sin, fourier_cos, fourier_sin, direction_jac, frame_jac, bin_jac, bin2_jac, plane_jac = stored
    dofs, use_directions, projection = layout.dofs, layout.use_directions, layout.projection
    n, n_dir, n_dof = direction_jac.shape
    n_frames, n_bins, n_bins2 = frame_jac.shape[1], bin_jac.shape[1], bin2_jac.shape[1]
    n_planes = plane_jac.shape[1]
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
        for k in range(n_frames):
            for dof in range(n_dof):
                grad_q[i, dof] += grad[i, column + k] * frame_jac[i, k, dof]
        column += n_frames
        for f in range(n_fourier):
            through = grad[i, column + n_fourier + f] * fourier_cos[i, f] - grad[i, column + f] * fourier_sin[i, f]
            for k in range(n_dir):
                grad_direction[k] += through * projection[k, f]
        column += 2 * n_fourier
        for k in range(n_bins):
            for dof in range(n_dof):
                grad_q[i, dof] += grad[i, column + k] * bin_jac[i, k, dof]
        column += n_bins
        for k in range(n_bins2):
            for dof in range(n_dof):
                grad_q[i, dof] += grad[i, column + k] * bin2_jac[i, k, dof]
        column += n_bins2
        for k in range(n_planes):
            for dof in range(n_dof):
                grad_q[i, dof] += grad[i, column + k] * plane_jac[i, k, dof]
        for k in range(n_dir):
            for dof in range(n_dof):
                grad_q[i, dof] += grad_direction[k] * direction_jac[i, k, dof]
    return grad_q


Pullback = Callable[[np.ndarray], np.ndarray]


class FeatureLayout(NamedTuple):
    """What the compiled kernels read of a feature map besides the poses: one tuple instead of fourteen
    arguments (a NamedTuple of arrays, which numba reads by field)."""

    dofs: np.ndarray  # angle features: the DOF each reads
    phases: np.ndarray  # ... and its phase, cos(q[dof] - phase)
    use_angles: bool
    use_directions: bool
    use_frames: bool
    reference: np.ndarray  # frames: the oracle's reference vector
    softening: float  # frames: the soft normalisation
    projection: np.ndarray  # fourier: (3 * n_segments, count), no columns without
    axes: np.ndarray  # the chain (kinematics.ChainArrays) of the canonical limb
    signs: np.ndarray
    joint_points: np.ndarray
    offsets: np.ndarray  # unit segment directions
    bin_frame: np.ndarray  # bins: the rotation into the oracle's torso frame
    bin_table: np.ndarray  # bins: (rows, 2 rows, channels), no channels without
    bin_table2: np.ndarray  # bins2: the second bone's table, in its oracle frame (reference above); likewise
    plane_count: int  # planes: how many (PLANES, their coefficients the bin table's last channels), else 0
    plane_count2: int  # planes2: likewise, from the second bin table
    fixed: np.ndarray  # planes2: the oracle's vector a in canonical coordinates (oracle_fixed_vector)


class FeatureMap:
    """Features of one limb and feature set, built once; evaluates values and their pullback.

    The pullback maps dC/dF (N, k) to dC/dq (N, n_dof) without forming the
    (N, k, n_dof) Jacobian: back-propagation continued through the features.
    Both are compiled loops over poses, so a single pose costs microseconds.
    """

    def __init__(
        self,
        spec: LimbSpec,
        name: str,
        projection: np.ndarray | None = None,
        reference: np.ndarray | None = None,
        softening: float = FRAME_SOFTENING,
        bin_frame: np.ndarray | None = None,
        bin_table: np.ndarray | None = None,
        bin_table2: np.ndarray | None = None,
    ) -> None:
        if name not in FEATURE_SETS:
            raise ValueError(f"unknown feature set {name!r}; choose one of {', '.join(FEATURE_SETS)}")
        parts = name.split("+")
        for needed, given, what in (
            ("fourier" in parts, projection, "a fourier projection"),
            (uses_frame_reference(name), reference, "a frame reference"),
            ("bins" in parts, bin_frame, "a bin frame"),
            ("bins" in parts, bin_table, "a bin table"),
            ("bins2" in parts, bin_table2, "a second bin table"),
        ):
            if needed != (given is not None):
                need = "needs" if given is None else "takes no"
                raise ValueError(f"feature set {name!r} {need} {what}")
        self.spec, self.name = spec, name
        self.canonical = canonical_limb(spec)
        self.dofs, self.phases = angle_layout(self.canonical)
        self.use_angles, self.use_directions, self.use_frames = (
            part in parts for part in ("angles", "directions", "frames")
        )
        self.chain = chain_arrays(self.canonical)
        n_directions = 3 * len(spec.segment_directions)
        self.projection = np.zeros((n_directions, 0)) if projection is None else np.asarray(projection, dtype=float)
        if self.projection.shape[0] != n_directions:
            raise ValueError(f"fourier projection must have {n_directions} rows, got {self.projection.shape}")
        self.reference = np.zeros(3) if reference is None else np.asarray(reference, dtype=float)
        if self.reference.shape != (3,):
            raise ValueError(f"the frame reference must have shape (3,), got {self.reference.shape}")
        if not softening > 0.0:
            raise ValueError(f"frame softening must be positive, got {softening}")
        self.softening = float(softening)
        self.bin_frame = np.eye(3) if bin_frame is None else np.asarray(bin_frame, dtype=float)
        self.bin_table = empty_bin_table() if bin_table is None else np.ascontiguousarray(bin_table, dtype=float)
        if self.bin_frame.shape != (3, 3) or not np.allclose(self.bin_frame @ self.bin_frame.T, np.eye(3)):
            raise ValueError(f"the bin frame must be a (3, 3) orthogonal matrix, got shape {self.bin_frame.shape}")
        self.bin_table2 = empty_bin_table() if bin_table2 is None else np.ascontiguousarray(bin_table2, dtype=float)
        for table in (self.bin_table, self.bin_table2):
            rows, columns = table.shape[:2] if table.ndim == 3 else (0, 0)
            if not (rows >= 1 and columns == 2 * rows):
                raise ValueError(f"a bin table must have shape (rows, 2 * rows, channels), got {table.shape}")
        plane_count, plane_count2 = (PLANES if part in parts else 0 for part in ("planes", "planes2"))
        for table, count in ((self.bin_table, plane_count), (self.bin_table2, plane_count2)):
            if table.shape[2] < 4 * count:
                raise ValueError(f"planes need {4 * count} channels of their bin table, got {table.shape}")
        if plane_count2 and len(spec.segment_directions) < 3:
            raise ValueError(f"feature set {name!r} reads a third bone, which {spec.name} has not")
        fixed = oracle_fixed_vector(spec, self.bin_frame, self.reference) if plane_count2 else np.zeros(3)
        n_frames = 3 * self.use_frames
        chain = self.chain
        self.layout = FeatureLayout(self.dofs, self.phases, self.use_angles, self.use_directions, self.use_frames,
                                    self.reference, self.softening, self.projection, chain.axes, chain.signs,
                                    chain.points, chain.directions, self.bin_frame, self.bin_table,
                                    self.bin_table2, plane_count, plane_count2, fixed)  # fmt: skip
        self.size = (
            len(self.dofs) * self.use_angles
            + n_directions * self.use_directions
            + n_frames
            + 2 * self.projection.shape[1]
            + self.bin_table.shape[2]
            + self.bin_table2.shape[2]
            - 3 * (plane_count + plane_count2)
        )

    def __call__(self, q: np.ndarray, pullback: bool = False) -> tuple[np.ndarray, Pullback | None]:
        """Features (N, k) of poses q (N, n_dof) in the limb's own coordinates, and optionally the pullback."""
        values, stored = feature_kernel(np.ascontiguousarray(q * self.spec.mirror_signs), self.layout, pullback)
        if not pullback:
            return values, None

        def pull(grad: np.ndarray) -> np.ndarray:
            grad = np.ascontiguousarray(grad, dtype=float)
            grad_q = pullback_kernel(grad, self.layout, stored)
            return grad_q * self.spec.mirror_signs  # the mirror is diagonal

        return values, pull
