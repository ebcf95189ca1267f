"""Small dense linear algebra of the Newton solver (3x3 blocks; numba, allocation-free).

:func:`chol_solve_shift` solves a module's 3x3 Hessian block (modified Cholesky, shifted until
positive definite); :func:`small_solve` the taut tendons' Schur complement (n <= 3). Both are
inlined into :func:`~origami_ros.model.active_set.active_set`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .layout import FASTMATH


@njit(cache=True, fastmath=FASTMATH, inline='always')
def chol_solve_shift(Hm: np.ndarray, rhs_cols: np.ndarray, ncols: int, out: np.ndarray,
                     L: np.ndarray, y: np.ndarray) -> float:
    """Solve ``(Hm + delta I) X = rhs`` for a 3x3 symmetric ``Hm`` (modified Cholesky).

    ``delta`` is the smallest of {0, 1e-8, 1e-7, ...} x scale that makes the matrix positive
    definite. ``L`` (3, 3) and ``y`` (3,) are work arrays. Returns delta.
    """
    scale = max(abs(Hm[0, 0]), abs(Hm[1, 1]), abs(Hm[2, 2]), 1e-12)
    delta = 0.0
    for attempt in range(20):
        ok = True
        for i in range(3):
            for j in range(i + 1):
                sacc = Hm[i, j] + (delta if i == j else 0.0)
                for k in range(j):
                    sacc -= L[i, k] * L[j, k]
                if i == j:
                    if sacc <= 1e-14 * scale:
                        ok = False
                        break
                    L[i, i] = math.sqrt(sacc)
                else:
                    L[i, j] = sacc / L[j, j]
            if not ok:
                break
        if ok:
            break
        delta = scale * (1e-8 * 10.0 ** attempt)
    chol_cols(L, rhs_cols, 0, ncols, out, y)
    return delta


@njit(cache=True, fastmath=FASTMATH, inline='always')
def chol_cols(L: np.ndarray, rhs_cols: np.ndarray, c0: int, c1: int, out: np.ndarray,
              y: np.ndarray) -> None:
    """Columns ``c0:c1`` of ``X`` from ``L L^T X = rhs`` (the factor of :func:`chol_solve_shift`).

    Each column depends on ``L`` and its own right-hand side only, so a column solved again
    with the same factor gets the same bits. ``y`` (3,) is a work array.
    """
    for c in range(c0, c1):
        for i in range(3):
            sacc = rhs_cols[i, c]
            for k in range(i):
                sacc -= L[i, k] * y[k]
            y[i] = sacc / L[i, i]
        for i in range(2, -1, -1):
            sacc = y[i]
            for k in range(i + 1, 3):
                sacc -= L[k, i] * out[k, c]
            out[i, c] = sacc / L[i, i]


@njit(cache=True, fastmath=FASTMATH, inline='always')
def small_solve(M: np.ndarray, rhs: np.ndarray, idx: np.ndarray, n: int, out: np.ndarray,
                A: np.ndarray) -> bool:
    """Solve ``M[idx, idx] x = rhs[idx]`` for n <= 3 selected rows (Gaussian elimination).

    ``A`` is a (3, 4) work array. Returns False when singular.
    """
    for p in range(n):
        for q in range(n):
            A[p, q] = M[idx[p], idx[q]]
        A[p, 3] = rhs[idx[p]]
    for c in range(n):
        piv = c
        for p in range(c + 1, n):
            if abs(A[p, c]) > abs(A[piv, c]):
                piv = p
        if abs(A[piv, c]) < 1e-300:
            return False
        if piv != c:
            for q in range(4):
                tmp = A[c, q]
                A[c, q] = A[piv, q]
                A[piv, q] = tmp
        for p in range(c + 1, n):
            f = A[p, c] / A[c, c]
            for q in range(c, 4):
                A[p, q] -= f * A[c, q]
    for c in range(n - 1, -1, -1):
        sacc = A[c, 3]
        for q in range(c + 1, n):
            sacc -= A[c, q] * out[idx[q]]
        out[idx[c]] = sacc / A[c, c]
    return True
