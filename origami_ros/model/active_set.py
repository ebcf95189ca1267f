"""Constraint handling of the Newton solver: tendon modes, chord activity, multipliers, KKT test.

Every tendon is TAUT (tension = multiplier), STALL (tension = F_l, the motor falls short) or
SLACK (tension 0); every chord is free or held at a bound of its box ``[b_min, b_ini]``.
:func:`active_set` makes modes, chord activity and multipliers consistent for the Newton model
(block-diagonal Hessian, 3x3 Schur complement of the taut tendons); :func:`kkt` gives the
first-order residuals that certify convergence.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .dense import chol_cols, chol_solve_shift, small_solve
from .layout import FASTMATH, P_BINI, P_BMIN, P_FL, P_TOLF, P_TOLK

TAUT = 0
STALL = 1
SLACK = 2


# Reference counting. numba increments and decrements an array's reference count (an atomic
# operation) whenever it binds the array to a variable: every array argument of an (inlined)
# helper, every array taken out of a tuple. Split into small helpers, the Newton loop did ~25 %
# more of these than the single-file kernels (counted with NUMBA_DEBUG_NRT=1), which cost ~5 % of
# the solve time (benchmarks/bench_model_ab.py). :func:`newton_equilibrium` and
# :func:`active_set` are therefore compiled without reference counting (``_nrt=False``, a
# target option of numba's ``jit``, checked with the numba pinned in requirements.txt): they
# allocate nothing (the workspace comes from :func:`solve_one`, which holds it, like every other
# array they touch, for the whole call), so there is nothing to count. Code that allocates
# (``np.empty``, ``.copy()``, array expressions) does not compile in them (a TypingError), so
# this cannot silently go wrong. The work arrays are grouped in small NamedTuples by the
# helpers that use them (each helper gets only its groups).


class Model(NamedTuple):
    """The Newton model at the current iterate and what the active-set pass makes of it.

    Attributes:
        G: (N, 3) total gradient at b.
        H: (N, 3, 3) total Hessian (at b, or at the previous iterate).
        r: (3,) tendon residuals A b - c, mm.
        free: (N, 3) bool, chord free (not held at a bound).
        Hinv_rhs: (N, 3, 4) H_F^-1 [G_F, e_1, e_2, e_3] per module.
        Tn: (3,) tension estimate of the active-set passes.
        ws: (21, 4) float scratch of :func:`active_set`.
        iw: (6,) int64 scratch of :func:`active_set`.
        Lc: (N, 3, 3) per module, the Cholesky factor behind ``Hinv_rhs``'s columns 1-3.
        fkey: (N, 3) bool, the chord activity that factor was computed for.
        hok: (N,) bool, the factor is of the current ``H`` (cleared where ``H`` is written).
        gok: (N,) bool, ``Hinv_rhs``'s column 0 is of this :func:`active_set` call's ``G``.
    """

    G: np.ndarray
    H: np.ndarray
    r: np.ndarray
    free: np.ndarray
    Hinv_rhs: np.ndarray
    Tn: np.ndarray
    ws: np.ndarray
    iw: np.ndarray
    Lc: np.ndarray
    fkey: np.ndarray
    hok: np.ndarray
    gok: np.ndarray


@njit(cache=True, fastmath=FASTMATH, inline='always')
def kkt(G: np.ndarray, r: np.ndarray, T: np.ndarray, mode: np.ndarray,
        free: np.ndarray) -> tuple[float, float]:
    """(stationarity, feasibility) residuals: max |G + T| over free chords; tendon constraints."""
    N = G.shape[0]
    stat = 0.0
    for j in range(N):
        for k in range(3):
            if free[j, k]:
                stat = max(stat, abs(G[j, k] + T[k]))
    feas = 0.0
    for k in range(3):
        if mode[k] == TAUT:
            feas = max(feas, abs(r[k]))
        elif mode[k] == STALL:
            feas = max(feas, -r[k])
        else:
            feas = max(feas, r[k])
    return stat, feas


@njit(cache=True, fastmath=FASTMATH, inline='always')
def is_free(bjk: float, gt: float, pinned: bool, b_ini: float, b_min: float) -> bool:
    """Whether a chord is free: not pinned, and not at a bound that its multiplier holds it on.

    ``gt`` is the chord's Lagrangian gradient ``G + T`` of its face.
    """
    bnd_eps = 1e-12 * b_ini
    at_up = bjk >= b_ini - bnd_eps
    at_lo = bjk <= b_min + bnd_eps
    return not ((at_up and gt < 0.0) or (at_lo and gt > 0.0) or pinned)


# no reference counting: see the note above Model
@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def active_set(b: np.ndarray, T: np.ndarray, mode: np.ndarray, md: Model, pin: np.ndarray,
               prm: np.ndarray, stats: np.ndarray) -> tuple[bool, bool]:
    """Tendon modes, chord activity and multipliers for the Newton model at ``b``.

    A few passes until the modes are consistent, for the model (``md.G``, ``md.H``) with the
    tendon residuals ``md.r``. ``T`` receives the (clamped) multipliers, ``mode`` and
    ``md.free`` are updated, ``md.Hinv_rhs[j]`` = H_F^-1 [G_F, e_1, e_2, e_3] of the final
    pass. The chords marked in ``pin`` (N, 3) bool are held at their bound whatever their
    multiplier sign (for the step only; the KKT test passes an all-False ``pin``).

    Returns:
        ``(ok, consistent)``: ok False when the Schur complement is singular.
    """
    G, H, r, free, Hinv_rhs, Tn, ws, iw, Lc, fkey, hok, gok = md
    N = b.shape[0]
    b_ini = prm[P_BINI]
    b_min = prm[P_BMIN]
    Fl = prm[P_FL]
    tolk = prm[P_TOLK]
    tolf = prm[P_TOLF]
    bnd_eps = 1e-12 * b_ini
    Hm = ws[3:6, 0:3]
    rhs = ws[6:9]
    M = ws[9:12, 0:3]
    A = ws[15:18]
    qv = ws[18, 0:3]
    rhs3 = ws[19, 0:3]
    y = ws[20, 0:3]
    nfree = iw[0:3]
    idx = iw[3:6]
    for k in range(3):
        Tn[k] = T[k]
    for j in range(N):
        gok[j] = False
    consistent = False
    for _ in range(8):
        stats[1] += 1
        for k in range(3):
            if mode[k] == STALL:
                Tn[k] = Fl
            elif mode[k] == SLACK:
                Tn[k] = 0.0
        changed = False
        # chord activity from the current tension estimate
        for j in range(N):
            for k in range(3):
                free[j, k] = is_free(b[j, k], G[j, k] + Tn[k], pin[j, k], b_ini, b_min)
        # per-module Newton solves: H_F^{-1} [G_F, e_1, e_2, e_3]. A module whose H block
        # and chord activity are those of its last factorisation keeps the factor and
        # columns 1-3 (they depend on nothing else) and solves column 0 again only for a new
        # G (once per call): the same operations on the same numbers, so the same bits.
        for j in range(N):
            same = hok[j]
            for p in range(3):
                if fkey[j, p] != free[j, p]:
                    same = False
            if same and gok[j]:
                continue
            for p in range(3):
                rhs[p, 0] = G[j, p] if free[j, p] else 0.0
            if same:
                chol_cols(Lc[j], rhs, 0, 1, Hinv_rhs[j], y)
            else:
                for p in range(3):
                    for q in range(3):
                        Hm[p, q] = H[j, p, q] if (free[j, p] and free[j, q]) else 0.0
                    if not free[j, p]:
                        Hm[p, p] = 1.0
                    for q in range(3):
                        rhs[p, 1 + q] = 1.0 if (free[j, p] and p == q) else 0.0
                chol_solve_shift(Hm, rhs, 4, Hinv_rhs[j], Lc[j], y)
                hok[j] = True
                for p in range(3):
                    fkey[j, p] = free[j, p]
            gok[j] = True
        # Schur complement M = A H^-1 A^T (diagonal in face blocks per module, summed),
        # q = A H^-1 G
        for k in range(3):
            nfree[k] = 0
            qv[k] = 0.0
            for m2 in range(3):
                M[k, m2] = 0.0
        for j in range(N):
            for k in range(3):
                if free[j, k]:
                    nfree[k] += 1
                qv[k] += Hinv_rhs[j, k, 0]
                for m2 in range(3):
                    M[k, m2] += Hinv_rhs[j, k, 1 + m2]
        # a stalled tendon without shortfall (r = 0) whose face has no free chord is not
        # stalled: its tension is not unique, report the smallest consistent value (as TAUT)
        for k in range(3):
            if mode[k] == STALL and nfree[k] == 0 and r[k] <= tolf:
                mode[k] = TAUT
                changed = True
        # taut tendons: M_tt T_t = r_t - q_t - M_tf T_f
        nt = 0
        for k in range(3):
            if mode[k] == TAUT and nfree[k] > 0:
                idx[nt] = k
                nt += 1
        for k in range(3):
            rhs3[k] = r[k] - qv[k]
            for m2 in range(3):
                if not (mode[m2] == TAUT and nfree[m2] > 0):
                    rhs3[k] -= M[k, m2] * Tn[m2]
        if nt > 0:
            if not small_solve(M, rhs3, idx, nt, Tn, A):
                return False, False
        # taut tendons without free chords: smallest consistent tension
        for k in range(3):
            if mode[k] == TAUT and nfree[k] == 0:
                lo_t = 0.0
                up_t = 1e300
                for j in range(N):
                    if b[j, k] <= b_min + bnd_eps:
                        lo_t = max(lo_t, -G[j, k])
                    else:
                        up_t = min(up_t, -G[j, k])
                if r[k] > tolf:
                    # chords too long: pull until the first straight chord starts to fold
                    Tn[k] = max(lo_t, up_t)
                else:
                    Tn[k] = lo_t
                if Tn[k] > Fl:
                    mode[k] = STALL
                    Tn[k] = Fl
                    changed = True
        # mode changes from the multipliers
        for k in range(3):
            if mode[k] == TAUT:
                if Tn[k] > Fl + tolk:
                    mode[k] = STALL
                    changed = True
                elif Tn[k] < -tolk:
                    mode[k] = SLACK
                    changed = True
        # chords whose activity flips with the new tension
        for j in range(N):
            for k in range(3):
                if is_free(b[j, k], G[j, k] + Tn[k], pin[j, k], b_ini, b_min) != free[j, k]:
                    changed = True
        if not changed:
            consistent = True
            break
    for k in range(3):
        if mode[k] == TAUT:
            Tn[k] = min(max(Tn[k], 0.0), Fl)
        T[k] = Tn[k]
    return True, consistent
