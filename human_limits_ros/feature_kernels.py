"""The feature map's compiled loops over poses: the features of each pose and their exact Jacobians, kept for
the pullback (dC/dF to dC/dq without forming the Jacobian), from the layout ``features.FeatureMap`` builds.
Each feature set is described in features.py; what each is, and why: docs/features.md.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .compiled_math import sincos
from .kinematics import chain_kinematics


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
def _second_bone(direction, direction_jac, reference, out, out_jac, s2_jac, pull):
    """The second bone in the oracle's exact frame built from the first (b = -direction, u the first bone's
    vector, v = (reference x u) / |reference x u|) into ``out``, with d/dq into ``out_jac`` when ``pull``;
    returns s^2 = |reference x u|^2, its d/dq into ``s2_jac``. The caller weighs by s^2, which vanishes where
    the frame is undefined (u along the reference); there, exactly, the vector and its derivative are left zero."""
    u, b = _bone(direction, 0), _bone(direction, 3)
    c = _cross(reference, u)
    s2 = _dot(c, c)
    out[:] = 0.0
    out_jac[:] = 0.0
    s2_jac[:] = 0.0
    if s2 < 1e-24:
        return s2
    scale = 1.0 / np.sqrt(s2)
    v = _scaled(c, scale)
    w = _cross(u, v)
    out[0], out[1], out[2] = _dot(u, b), _dot(v, b), _dot(w, b)
    if not pull:
        return s2
    for dof in range(direction_jac.shape[1]):
        du, db = _bone_derivative(direction_jac, 0, dof), _bone_derivative(direction_jac, 3, dof)
        dc = _cross(reference, du)
        s2_jac[dof] = 2.0 * _dot(c, dc)
        dv = _normalised_derivative(c, dc, scale)
        dw = _plus(_cross(du, v), _cross(u, dv))
        out_jac[0, dof] = _dot(b, du) + _dot(u, db)
        out_jac[1, dof] = _dot(b, dv) + _dot(v, db)
        out_jac[2, dof] = _dot(b, dw) + _dot(w, db)
    return s2


@njit(cache=True, nogil=True, error_model="numpy")
def _third_bone(direction, direction_jac, reference, fixed, out, out_jac, weight_jac, pull):
    """The third bone in the oracle's frame built from the second (u its vector, a = the second bone's frame
    times ``fixed``, v = (a x u) / |a x u|, w = u x v) into ``out``, with d/dq into ``out_jac`` when ``pull``;
    returns the weight s1^2 s^2 (s1^2 = |reference x first bone|^2, s^2 = |a x u|^2), its d/dq into
    ``weight_jac``, which vanishes where either frame is undefined; there the vector and its derivative are
    left zero."""
    n_dof = direction_jac.shape[1]
    u1, u, b = _bone(direction, 0), _bone(direction, 3), _bone(direction, 6)
    c1 = _cross(reference, u1)
    s1 = _dot(c1, c1)
    out[:] = 0.0
    out_jac[:] = 0.0
    weight_jac[:] = 0.0
    if s1 < 1e-24:
        return 0.0
    scale1 = 1.0 / np.sqrt(s1)
    v1 = _scaled(c1, scale1)
    w1 = _cross(u1, v1)
    a = _plus(_plus(_scaled(u1, fixed[0]), _scaled(v1, fixed[1])), _scaled(w1, fixed[2]))
    c = _cross(a, u)
    s = _dot(c, c)
    if s < 1e-24:
        return 0.0
    scale = 1.0 / np.sqrt(s)
    v = _scaled(c, scale)
    w = _cross(u, v)
    out[0], out[1], out[2] = _dot(u, b), _dot(v, b), _dot(w, b)
    if not pull:
        return s1 * s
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
    return s1 * s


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
def _rotated(frame, x0, x1, x2):
    """frame (3 x 3) times the vector (x0, x1, x2), as a 3-tuple; each row summed from 0.0 in order."""
    return (0.0 + frame[0, 0] * x0 + frame[0, 1] * x1 + frame[0, 2] * x2,
            0.0 + frame[1, 0] * x0 + frame[1, 1] * x1 + frame[1, 2] * x2,
            0.0 + frame[2, 0] * x0 + frame[2, 1] * x1 + frame[2, 2] * x2)  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy")
def _bin_features(direction, direction_jac, bin_frame, table, sums, out, out_jac, pull):
    """The ``bins`` features of one pose: cos^2(elevation) times the table's B-spline at the first bone's
    (azimuth, elevation) in the oracle's torso frame, with d/dq when ``pull``; ``sums`` (3, >= channels) is
    the caller's scratch for the spline and its two derivatives.

    Knots sit at the bin centres, periodic in azimuth and clamped in elevation. With b the unit bone in the
    oracle's frame and r = cos(elevation) = |b_xy|, r^2 d(azimuth) and r^2 d(elevation) have no 1/r left:
    the gradient stays bounded at the poles, where the features vanish."""
    rows, columns, channels = table.shape
    width = 2.0 * np.pi / columns
    b = _rotated(bin_frame, direction[0], direction[1], direction[2])
    r2 = b[0] * b[0] + b[1] * b[1]
    r = np.sqrt(r2)
    azimuth, elevation = np.arctan2(b[1], b[0]), np.arctan2(b[2], r)
    wa, sa, ia = _spline_weights((azimuth + np.pi) / width - 0.5)
    we, se, ie = _spline_weights((elevation + 0.5 * np.pi) / width - 0.5)
    spline, d_azimuth, d_elevation = sums[0, :channels], sums[1, :channels], sums[2, :channels]
    sums[:, :channels] = 0.0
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
        db = _rotated(bin_frame, direction_jac[0, dof], direction_jac[1, dof], direction_jac[2, dof])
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
    s2, s2_jac, weight_jac = 0.0, np.zeros(n_dof), np.zeros(n_dof)
    sums = np.empty((3, max(n_table, n_table2)))  # _bin_features' scratch, one for every pose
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
            _bin_features(direction, one_direction_jac, layout.bin_frame, bin_table, sums, bins, one_bin_jac, pull)
            values[i, column : column + n_bins] = bins[:n_bins]
            if pull:
                bin_jac[i] = one_bin_jac[:n_bins]
            column += n_bins
        if n_table2 or n_planes:
            s2 = _second_bone(direction, one_direction_jac, layout.reference, second, second_jac, s2_jac, pull)
        if n_table2:
            _bin_features(second, second_jac, identity, layout.bin_table2, sums, bins2, one_bin2_jac, pull)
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
            weight = _third_bone(direction, one_direction_jac, layout.reference, layout.fixed, third, third_jac,
                                 weight_jac, pull)  # fmt: skip
            _plane_features(bins2, one_bin2_jac, n_bins2, third, third_jac, weight, weight_jac, n_planes2,
                            planes[n_planes:], one_plane_jac[n_planes:], pull)  # fmt: skip
        values[i, column : column + n_planes + n_planes2] = planes
        if pull:
            plane_jac[i] = one_plane_jac
    return values, (angle_sin, fourier_cos, fourier_sin, direction_jac, frame_jac, bin_jac, bin2_jac, plane_jac)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _pull_block(grad_q, grad, i, column, jac):
    """grad_q[i] += dC/dF of one block of features (from ``column``) times their Jacobian jac[i] (k, n_dof);
    the column after the block."""
    for k in range(jac.shape[1]):
        for dof in range(grad_q.shape[1]):
            grad_q[i, dof] += grad[i, column + k] * jac[i, k, dof]
    return column + jac.shape[1]


@njit(cache=True, nogil=True, error_model="numpy")
def pullback_kernel(grad, layout, stored):
    """dC/dq_canonical from dC/dF (N, k), through the feature derivatives ``stored`` by feature_kernel."""
    angle_sin, fourier_cos, fourier_sin, direction_jac, frame_jac, bin_jac, bin2_jac, plane_jac = stored
    dofs, use_directions, projection = layout.dofs, layout.use_directions, layout.projection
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
        column = _pull_block(grad_q, grad, i, column, frame_jac)
        for f in range(n_fourier):
            through = grad[i, column + n_fourier + f] * fourier_cos[i, f] - grad[i, column + f] * fourier_sin[i, f]
            for k in range(n_dir):
                grad_direction[k] += through * projection[k, f]
        column += 2 * n_fourier
        for block in (bin_jac, bin2_jac, plane_jac):
            column = _pull_block(grad_q, grad, i, column, block)
        for k in range(n_dir):
            for dof in range(n_dof):
                grad_q[i, dof] += grad_direction[k] * direction_jac[i, k, dof]
    return grad_q
