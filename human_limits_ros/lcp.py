"""The LCP of one simulator step, compiled: the learned row (on C, linearised where a velocity ends the step)
and the box rows, in DART's coordinates (q_dart = signs * q), solved exactly by pivoting over active sets,
with Gauss-Seidel only where pivoting fails. The formulation and its measured reasons: docs/simulator.md.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

# Relative compliance on the LCP diagonal: keeps the active rows' system regular when the learned row is
# (nearly) parallel to a box row, and changes a well-posed answer by one part in 10^9 (DART's CFM too).
CONSTRAINT_FORCE_MIXING = 1e-9
GAUSS_SEIDEL_SWEEPS = 100  # only when exact pivoting fails (a singular or cycling active set)


class Box(NamedTuple):
    """The training box in DART's coordinates (q_dart = signs * q), as the compiled row builders read it."""

    signs: np.ndarray
    bounded_dofs: np.ndarray  # the DOFs with box rows, in row order
    lower: np.ndarray
    upper: np.ndarray


@njit(cache=True, nogil=True)
def build_rows(q, goal, value_at, gradient_at, v_at, v_free, dt, box, rows, targets):  # pragma: no cover - compiled
    """The learned row linearised where velocity v_at ends the step, G v+ >= G v_at + (goal - C(q + dt v_at)) / dt,
    and the box rows' targets (their G is fixed). Returns whether v_free violates any row: if not, lam = 0."""
    at, free = 0.0, 0.0
    for j in range(q.shape[0]):
        rows[0, j] = gradient_at[j] * box.signs[j]
        at += rows[0, j] * v_at[j]
        free += rows[0, j] * v_free[j]
    targets[0] = at + (goal - value_at) / dt
    any_box_row = box_violated(q, box, v_free, dt, targets[1:])  # fills the targets
    return any_box_row or free < targets[0]


@njit(cache=True, nogil=True)
def box_violated(q, box, v_free, dt, targets):  # pragma: no cover - compiled
    """The box rows' targets alone (the learned constraint off); returns whether v_free violates one."""
    violated, row = False, 0
    for j in box.bounded_dofs:
        targets[row] = (box.lower[j] - q[j]) / dt
        targets[row + 1] = (q[j] - box.upper[j]) / dt
        violated |= v_free[j] < targets[row] or -v_free[j] < targets[row + 1]
        row += 2
    return violated


@njit(cache=True, nogil=True)
def solve_rows(rows, targets, v_free, mass, implicit, dt, impulses, force, v_plus):  # pragma: no cover - compiled
    """The step's LCP: lam >= 0, G v+ - b >= 0, complementary, v+ = v_free + W G^T lam; force = G^T lam / dt.

    W is the inverse of DART's augmented mass matrix M + dt D + dt^2 K, from the mass matrix M and the joints'
    damping D and spring stiffness K (``implicit``, 2 x n), which DART integrates implicitly: exactly what
    ``getAugMassMatrix`` returns, at less cost (docs/dartpy.md).
    Writes force and v+; returns the first row's slack G_0 v+ - b_0 (>= 0, 0 where it pushes)."""
    m, n = rows.shape
    # W G^T by Cholesky of the (symmetric positive definite) augmented mass matrix: n <= 6, by hand.
    factor = np.zeros((n, n))
    for j in range(n):
        total = mass[j, j] + dt * implicit[0, j] + dt * dt * implicit[1, j]
        for k in range(j):
            total -= factor[j, k] * factor[j, k]
        factor[j, j] = np.sqrt(total)
        for i in range(j + 1, n):
            total = mass[i, j]
            for k in range(j):
                total -= factor[i, k] * factor[j, k]
            factor[i, j] = total / factor[j, j]
    w_rows = np.empty((n, m))
    for r in range(m):
        for i in range(n):  # forward substitution, L y = g_r
            total = rows[r, i]
            for k in range(i):
                total -= factor[i, k] * w_rows[k, r]
            w_rows[i, r] = total / factor[i, i]
        for i in range(n - 1, -1, -1):  # back substitution, L^T x = y
            total = w_rows[i, r]
            for k in range(i + 1, n):
                total -= factor[k, i] * w_rows[k, r]
            w_rows[i, r] = total / factor[i, i]
    # Products as loops: numba's ``@`` calls BLAS, whose call costs more than these few multiplications.
    delassus, residual = np.empty((m, m)), np.empty(m)
    for i in range(m):
        for r in range(m):
            total = 0.0
            for j in range(n):
                total += rows[i, j] * w_rows[j, r]
            delassus[i, r] = total
        delassus[i, i] *= 1.0 + CONSTRAINT_FORCE_MIXING
        total = -targets[i]
        for j in range(n):
            total += rows[i, j] * v_free[j]
        residual[i] = total
    if not pivot(delassus, residual, impulses):
        gauss_seidel(delassus, residual, impulses)
    slack = -targets[0]
    for j in range(n):
        total, change = 0.0, 0.0
        for i in range(m):
            total += rows[i, j] * impulses[i]
            change += w_rows[j, i] * impulses[i]
        force[j] = total / dt
        v_plus[j] = v_free[j] + change
        slack += rows[0, j] * v_plus[j]
    return slack


@njit(cache=True, nogil=True)
def pivot(delassus, residual, impulses):  # pragma: no cover - compiled
    """Exact LCP (A lam + r >= 0, lam >= 0, complementary) by active-set pivoting: the active rows' equations
    are solved exactly, a negative impulse leaves the set, the worst violated row joins it. Returns False
    if it cycles or meets a singular set (then Gauss-Seidel takes over from where it stopped)."""
    m = residual.shape[0]
    active = residual < 0.0
    slack_tolerance = 1e-9 * (1.0 + np.abs(residual).max())
    for _ in range(4 * m):
        impulses[:] = 0.0
        index = np.flatnonzero(active)
        k = index.shape[0]
        if k:
            matrix, rhs = np.empty((k, k)), np.empty(k)
            for a in range(k):
                rhs[a] = -residual[index[a]]
                for b in range(k):
                    matrix[a, b] = delassus[index[a], index[b]]
            singular = 1e-12 * np.abs(matrix).max()
            for c in range(k):  # Gaussian elimination with partial pivoting
                p = c + np.argmax(np.abs(matrix[c:, c]))
                if abs(matrix[p, c]) <= singular:
                    return False
                if p != c:
                    for b in range(k):
                        matrix[c, b], matrix[p, b] = matrix[p, b], matrix[c, b]
                    rhs[c], rhs[p] = rhs[p], rhs[c]
                for r in range(c + 1, k):
                    f = matrix[r, c] / matrix[c, c]
                    for b in range(c, k):
                        matrix[r, b] -= f * matrix[c, b]
                    rhs[r] -= f * rhs[c]
            for c in range(k - 1, -1, -1):
                total = rhs[c]
                for b in range(c + 1, k):
                    total -= matrix[c, b] * impulses[index[b]]
                impulses[index[c]] = total / matrix[c, c]
            worst = index[np.argmin(impulses[index])]
            if impulses[worst] < 0.0:
                active[worst] = False
                continue
        worst, lowest = -1, -slack_tolerance
        for i in range(m):
            if active[i]:
                continue
            slack = residual[i]
            for b in range(m):
                slack += delassus[i, b] * impulses[b]
            if slack < lowest:
                worst, lowest = i, slack
        if worst < 0:
            return True
        active[worst] = True
    return False


@njit(cache=True, nogil=True)
def gauss_seidel(delassus, residual, impulses):  # pragma: no cover - compiled
    """Projected Gauss-Seidel, warm-started from ``impulses`` (clipped to >= 0): the fallback of pivot."""
    m = residual.shape[0]
    for i in range(m):
        impulses[i] = max(impulses[i], 0.0)
    for _ in range(GAUSS_SEIDEL_SWEEPS):
        change = 0.0
        for i in range(m):
            if delassus[i, i] <= 0.0:  # a zero row (a flat network) cannot push
                continue
            slack = residual[i]
            for k in range(m):
                slack += delassus[i, k] * impulses[k]
            updated = max(0.0, impulses[i] - slack / delassus[i, i])
            change = max(change, abs(updated - impulses[i]) * delassus[i, i])
            impulses[i] = updated
        if change < 1e-12:
            break
