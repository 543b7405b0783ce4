"""One pose's network output and its gradient as one compiled loop, from the network packed into three arrays.

The simulator evaluates one pose a step from Python, and each numba call pays a dispatch for every array it is
handed: the network as nested tuples (the mirror, the feature layout, the layers) is 22 arrays and cost 2.7 us
of dispatch a call, as much as a fifth of the evaluation. Packed into one float64, one float32 and one int64
array it costs 0.6 us; the kernels take views of them (docs/simulator.md, "Where a step's time goes").
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .compiled_math import tanh32
from .feature_kernels import FeatureLayout, feature_kernel, pullback_kernel

# Slots of the packed arrays: where each array lies in its buffer and its shape, in the header at the start of
# the int64 array. float64: the mirror signs, then the layout's float arrays (FeatureLayout's order) and the
# softening; int64: the layout's int arrays and the flags; float32: each layer's weight and bias.
MIRROR, PHASES, REFERENCE, PROJECTION, SIGNS, OFFSETS, BIN_FRAME, BIN_TABLE, BIN_TABLE2, FIXED, SOFTENING = range(11)
DOFS, AXES, JOINT_POINTS, FLAGS = range(11, 15)
FIRST_LAYER = 15  # layer k's weight at FIRST_LAYER + 2 k, its bias after it
USE_ANGLES, USE_DIRECTIONS, USE_FRAMES, PLANE_COUNT, PLANE_COUNT2, SIGMOID = range(6)  # in the FLAGS slot
HEADER = 1  # ints[0] is the number of layers; slot k's (start, shape padded to 3) at ints[HEADER + 4 k :]


def pack_network(
    mirror: np.ndarray, layout: FeatureLayout, layers: list[tuple[np.ndarray, np.ndarray]], sigmoid: bool
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(float64, float32, int64) arrays holding a network for ``one_pose_value``: the limb's mirror signs, its
    feature layout, its float32 (weight, bias) layers, and whether its output is the paper's sigmoid."""
    flags = (layout.use_angles, layout.use_directions, layout.use_frames, layout.plane_count, layout.plane_count2,
             sigmoid)  # fmt: skip
    doubles = [mirror, layout.phases, layout.reference, layout.projection, layout.signs, layout.offsets,
               layout.bin_frame, layout.bin_table, layout.bin_table2, layout.fixed,
               np.array([layout.softening])]  # fmt: skip
    integers = [layout.dofs, layout.axes, layout.joint_points, np.array(flags, dtype=np.int64)]
    singles = [array for layer in layers for array in layer]
    header_size = HEADER + 4 * (len(doubles) + len(integers) + len(singles))
    header = [len(layers)]
    buffers = []
    for arrays, dtype, start in ((doubles, np.float64, 0), (integers, np.int64, header_size), (singles, np.float32, 0)):
        for array in arrays:
            shape = (*array.shape, 1, 1, 1)[:3]
            header += [start, *shape]
            start += array.size
        buffers.append(np.concatenate([np.ravel(array).astype(dtype) for array in arrays]))
    doubles_buffer, integer_data, singles_buffer = buffers
    return doubles_buffer, singles_buffer, np.concatenate([np.array(header, dtype=np.int64), integer_data])


@njit(cache=True, nogil=True, inline="always")
def _view(buffer, ints, slot):  # pragma: no cover - compiled
    """Slot ``slot``'s array as a flat view of ``buffer`` and its shape."""
    row = HEADER + 4 * slot
    start, size = ints[row], ints[row + 1] * ints[row + 2] * ints[row + 3]
    return buffer[start : start + size], ints[row + 1], ints[row + 2], ints[row + 3]


@njit(cache=True, nogil=True, inline="always")
def _vector(buffer, ints, slot):  # pragma: no cover - compiled
    return _view(buffer, ints, slot)[0]


@njit(cache=True, nogil=True, inline="always")
def _matrix(buffer, ints, slot):  # pragma: no cover - compiled
    flat, rows, columns, _ = _view(buffer, ints, slot)
    return flat.reshape((rows, columns))


@njit(cache=True, nogil=True, inline="always")
def _cube(buffer, ints, slot):  # pragma: no cover - compiled
    flat, rows, columns, depth = _view(buffer, ints, slot)
    return flat.reshape((rows, columns, depth))


@njit(cache=True, nogil=True)
def _layout(doubles, ints):  # pragma: no cover - compiled
    """The FeatureLayout held by a packed network, as views."""
    flags = _vector(ints, ints, FLAGS)
    return FeatureLayout(
        _vector(ints, ints, DOFS), _vector(doubles, ints, PHASES), flags[USE_ANGLES] != 0,
        flags[USE_DIRECTIONS] != 0, flags[USE_FRAMES] != 0, _vector(doubles, ints, REFERENCE),
        _vector(doubles, ints, SOFTENING)[0], _matrix(doubles, ints, PROJECTION), _vector(ints, ints, AXES),
        _vector(doubles, ints, SIGNS), _vector(ints, ints, JOINT_POINTS), _matrix(doubles, ints, OFFSETS),
        _matrix(doubles, ints, BIN_FRAME), _cube(doubles, ints, BIN_TABLE), _cube(doubles, ints, BIN_TABLE2),
        flags[PLANE_COUNT], flags[PLANE_COUNT2], _vector(doubles, ints, FIXED),
    )  # fmt: skip


@njit(cache=True, fastmath=True, nogil=True, error_model="numpy", inline="always")
def _add_product(weight, x, out):  # pragma: no cover - compiled
    """out += x W (W: inputs x outputs), four rows of W a pass over ``out``, which each pass reads and writes once
    (one row a pass: the one-pose evaluation 10-14 % slower, the same bits; docs/simulator.md)."""
    rows, columns = weight.shape
    i = 0
    while i + 4 <= rows:
        a, b, c, d = x[i], x[i + 1], x[i + 2], x[i + 3]
        for j in range(columns):
            out[j] += (weight[i, j] * a + weight[i + 1, j] * b) + (weight[i + 2, j] * c + weight[i + 3, j] * d)
        i += 4
    for k in range(i, rows):
        for j in range(columns):
            out[j] += weight[k, j] * x[k]


@njit(cache=True, fastmath=True, nogil=True, error_model="numpy", inline="always")
def _product(weight, y):  # pragma: no cover - compiled
    """W y (W: inputs x outputs): the dot products of four rows of W with y a pass over y."""
    rows, columns = weight.shape
    out = np.empty(rows, dtype=np.float32)
    i = 0
    while i + 4 <= rows:
        t0, t1, t2, t3 = np.float32(0.0), np.float32(0.0), np.float32(0.0), np.float32(0.0)
        for j in range(columns):
            yj = y[j]
            t0 += weight[i, j] * yj
            t1 += weight[i + 1, j] * yj
            t2 += weight[i + 2, j] * yj
            t3 += weight[i + 3, j] * yj
        out[i], out[i + 1], out[i + 2], out[i + 3] = t0, t1, t2, t3
        i += 4
    for k in range(i, rows):
        total = np.float32(0.0)
        for j in range(columns):
            total += weight[k, j] * y[j]
        out[k] = total
    return out


@njit(cache=True, fastmath=True, nogil=True, error_model="numpy")
def network_output(q, network):  # pragma: no cover - compiled
    """The network's output z and dz/dq of one pose (n_dof,), before the output's transform, from a packed
    network: the layers as compiled loops, the same arithmetic as the batched matrix products."""
    doubles, singles, ints = network
    mirror = _vector(doubles, ints, MIRROR)
    layout = _layout(doubles, ints)
    features, stored = feature_kernel((q * mirror).reshape(1, -1), layout, True)
    n_hidden = ints[0] - 1
    width = 0
    for layer in range(n_hidden):
        width = max(width, ints[HEADER + 4 * (FIRST_LAYER + 2 * layer) + 2])
    slopes = np.empty((n_hidden, width), dtype=np.float32)
    one = np.float32(1.0)
    hidden = features[0].astype(np.float32)
    for layer in range(n_hidden):
        weight = _matrix(singles, ints, FIRST_LAYER + 2 * layer)
        out = _vector(singles, ints, FIRST_LAYER + 2 * layer + 1).copy()
        _add_product(weight, hidden, out)
        for j in range(out.shape[0]):
            y = tanh32(out[j])
            out[j] = y
            slopes[layer, j] = one - y * y
        hidden = out
    last = _matrix(singles, ints, FIRST_LAYER + 2 * n_hidden)
    z = _vector(singles, ints, FIRST_LAYER + 2 * n_hidden + 1)[0]
    back = np.empty(hidden.shape[0], dtype=np.float32)
    for i in range(hidden.shape[0]):
        z += last[i, 0] * hidden[i]
        back[i] = last[i, 0]
    for layer in range(n_hidden - 1, -1, -1):
        weight = _matrix(singles, ints, FIRST_LAYER + 2 * layer)
        for j in range(weight.shape[1]):
            back[j] *= slopes[layer, j]
        back = _product(weight, back)
    grad = pullback_kernel(back.astype(np.float64).reshape(1, -1), layout, stored)[0]
    for j in range(grad.shape[0]):
        grad[j] *= mirror[j]
    return float(z), grad


@njit(cache=True, nogil=True)
def one_pose_value(q, network):  # pragma: no cover - compiled
    """C and dC/dq (n_dof,) of one pose (n_dof,), unchecked, from a packed network (``LimbModel.network``):
    what ``LimbModel.evaluate_one`` returns, callable from other compiled code (the simulator's step)."""
    z, grad = network_output(q, network)
    if _vector(network[2], network[2], FLAGS)[SIGMOID] == 0:
        return z, grad  # the output is C itself (model.DISTANCE)
    sigmoid = 0.5 * (1.0 + np.tanh(0.5 * z))
    return sigmoid - 0.5, sigmoid * (1.0 - sigmoid) * grad
