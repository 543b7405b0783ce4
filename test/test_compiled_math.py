import numpy as np
from numba import njit

from human_limits_ros.compiled_math import sincos
from human_limits_ros.model import tanh_layer


@njit(error_model="numpy")
def sincos_of(x):
    sin, cos = np.empty_like(x), np.empty_like(x)
    for i in range(x.shape[0]):
        sin[i], cos[i] = sincos(x[i])
    return sin, cos


def test_the_layers_tanh_is_within_3e_7_of_tanh_and_its_slope_is_one_minus_its_square():
    """The hidden layers' rational tanh, through the batch kernel that runs it, on a dense float32 grid."""
    x = np.concatenate([np.linspace(-12.0, 12.0, 2_000_001), [0.0, 1e-30, -1e-30, 9.0, -9.0, 1e30, -1e30]])
    layer, slope = x.astype(np.float32).reshape(1, -1), np.empty((1, len(x)), dtype=np.float32)
    tanh_layer(layer, np.zeros(len(x), dtype=np.float32), slope)
    exact = np.tanh(x.astype(np.float32).astype(np.float64))
    assert np.abs(layer[0] - exact).max() < 3e-7
    assert np.abs(layer[0]).max() <= 1.0 and layer[0][len(x) - 7] == 0.0
    np.testing.assert_array_equal(layer[0][::-1][7:], -layer[0][: len(x) - 7])  # odd
    np.testing.assert_allclose(slope[0], 1.0 - layer[0].astype(np.float64) ** 2, atol=1e-7)


def test_sincos_is_within_3e_16_of_libm_over_ten_thousand_radians(rng):
    """Dense near zero and the quadrant boundaries, random far out, and the exact points."""
    quarters = np.pi / 2 * np.arange(-40, 41)
    x = np.concatenate([
        np.linspace(-50.0, 50.0, 2_000_001),
        (quarters[:, None] + np.linspace(-1e-9, 1e-9, 21)).ravel(),
        rng.uniform(-1e4, 1e4, 1_000_000),
        [0.0, -0.0, 1e-300, np.pi / 4, np.pi / 2, np.pi, 2 * np.pi],
    ])  # fmt: skip
    sin, cos = sincos_of(x)
    assert np.abs(sin - np.sin(x)).max() < 3e-16
    assert np.abs(cos - np.cos(x)).max() < 3e-16
    assert sincos_of(np.array([0.0]))[0][0] == 0.0 and sincos_of(np.array([0.0]))[1][0] == 1.0
