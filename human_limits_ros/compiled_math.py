"""Elementary functions written as arithmetic that the compiler vectorises, for the network's compiled loops.

On this project's machines numpy's float32 tanh, and libm's tanh, sin and cos inside numba loops, run one
element at a time (4-27 ns each). These are multiplications, additions, comparisons and at most one division,
which LLVM runs 4 or 8 elements an instruction in loops compiled with ``error_model="numpy"`` (the python
error model's check of each division keeps a loop scalar). Each function's accuracy is checked by
test_compiled_math; what they gained: docs/benchmarks.md.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# tanh(x) = x P(u) / Q(u), u = (x / TANH_CLAMP)^2 on |x| <= TANH_CLAMP (beyond, tanh is 1 in float32): a rational
# least-squares fit on [0, 9], within 3e-7 of tanh in float32 arithmetic (libm's float32 tanh: 6e-8).
TANH_CLAMP = 9.0
TANH_NUMERATOR = (1.0, 11.0778952, 25.3518124, 14.8405151, 1.30883217, -0.0421412252)  # coefficients of u^0...
TANH_DENOMINATOR = (1.0, 38.0778923, 178.655136, 208.919739, 55.1794662)

# sin and cos in float64: x = k pi/2 + r with |r| <= pi/4, then Taylor polynomials of r to r^15 and r^16
# (their truncation < 5e-17 there), and the quadrant k mod 4 picks and signs them. pi/2 is split into three
# parts (Cody and Waite), the first two of 30 significant bits, so that k times each is exact for |k| < 2^23:
# within 3e-16 of libm's for |x| <= 1e4, and meaningless far beyond 2^23 pi/2: for the Fourier features' phases,
# within 35 rad whatever the pose, not for a pose's own angles (a fuzzed 1.7e19 rad gave NaN through these).
TWO_OVER_PI = 2.0 / np.pi
HALF_PI_PARTS = (1.570796325802803, 9.920935791635221e-10, 5.170182981794105e-19)
SIN_TAYLOR = (-1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800, 1 / 6227020800, -1 / 1307674368000)
COS_TAYLOR = (-1 / 2, 1 / 24, -1 / 720, 1 / 40320, -1 / 3628800, 1 / 479001600, -1 / 87178291200,
              1 / 20922789888000)  # fmt: skip


@njit(inline="always", fastmath=True, error_model="numpy")
def tanh32(x):  # pragma: no cover - compiled
    """tanh of a float32."""
    x = min(max(x, np.float32(-TANH_CLAMP)), np.float32(TANH_CLAMP))
    u = x * x * np.float32(1.0 / TANH_CLAMP**2)
    numerator, denominator = np.float32(TANH_NUMERATOR[-1]), np.float32(TANH_DENOMINATOR[-1])
    for k in range(len(TANH_NUMERATOR) - 2, -1, -1):
        numerator = numerator * u + np.float32(TANH_NUMERATOR[k])
    for k in range(len(TANH_DENOMINATOR) - 2, -1, -1):
        denominator = denominator * u + np.float32(TANH_DENOMINATOR[k])
    return min(max(x * numerator / denominator, np.float32(-1.0)), np.float32(1.0))


@njit(inline="always", error_model="numpy")
def sincos(x):  # pragma: no cover - compiled
    """(sin x, cos x) of a float64; without fastmath, which could reorder the exact reduction."""
    k = np.floor(x * TWO_OVER_PI + 0.5)
    r = ((x - k * HALF_PI_PARTS[0]) - k * HALF_PI_PARTS[1]) - k * HALF_PI_PARTS[2]
    r2 = r * r
    sin_tail, cos_tail = SIN_TAYLOR[-1], COS_TAYLOR[-1]
    for j in range(len(SIN_TAYLOR) - 2, -1, -1):
        sin_tail = sin_tail * r2 + SIN_TAYLOR[j]
    for j in range(len(COS_TAYLOR) - 2, -1, -1):
        cos_tail = cos_tail * r2 + COS_TAYLOR[j]
    sin_r, cos_r = r + r * r2 * sin_tail, 1.0 + r2 * cos_tail
    quadrant = k - 4.0 * np.floor(0.25 * k)  # 0, 1, 2 or 3
    odd = quadrant == 1.0 or quadrant == 3.0
    sin, cos = (cos_r, sin_r) if odd else (sin_r, cos_r)
    return (-sin if quadrant >= 2.0 else sin), (-cos if quadrant == 1.0 or quadrant == 2.0 else cos)
