"""The equilibrium solver: active-set Newton on the chords with quasi-static continuation.

The tendon problem ``min E + F_l sum u`` s.t. ``sum_j b_k^j <= N b_ini - d_k + u_k`` is solved
as ``A b - u + v = c`` with ``u, v >= 0``: every tendon is in one of three modes, TAUT
(``u = v = 0``, tension = multiplier), STALL (``u > 0``, tension = F_l) or SLACK (``v > 0``,
tension 0). A primal active-set Newton method (block-diagonal Hessian, 3x3 Schur complement
for the taut tendons, modified Cholesky for indefinite blocks, ratio tests for mode changes,
projection on the chord box, backtracking on the exact merit
``Phi(b) = E(b) + F_l sum_k max(0, (A b - c)_k)``) converges in a few iterations from a
nearby equilibrium. Large displacement changes are split into increments of at most
``substep_mm`` per tendon (quasi-static continuation along the straight path).

Cost per Newton iteration (see :func:`newton_equilibrium`): every iterate, line-search trials
included, gets FK + energy + gradient in one pass, its FK warm-started from the tangent
prediction ``psi + dpsi/db (b_trial - b)``; convergence (stationarity <= ``tol_kkt`` on the free
chords, tendon feasibility <= ``tol_feas``) is tested at every iterate, first with the previous
iterate's Hessian (the test depends on the gradient; any multipliers passing it certify
first-order optimality), and only when that fails is the Hessian evaluated there, unless the
last step was a small full Newton step (< ``H_REUSE_STEP``), after which the previous Hessian
serves for one more (chord-Newton) step. A solve is reported converged only after a passed
test; there is no exit on a small step.

Energy, gradient and Hessian come from :mod:`origami_ros.model.energy`; the packed inputs from
:mod:`origami_ros.model.layout`. The public, validating wrapper is
:class:`~origami_ros.model.forward.ForwardModel`.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .energy import gamma_sq_derivs, joint_eval, joint_hessian
from .layout import (
    L_DP,
    L_E,
    L_G,
    L_LEN,
    P_BINI,
    P_BMIN,
    P_FL,
    P_MAXIT,
    P_SUB,
    P_TOLF,
    P_TOLK,
    W_ROWS,
    X_ROWS,
    Arm,
)

H_REUSE_STEP = 0.2   # mm, after a full Newton step smaller than this the next keeps its Hessian

TAUT = 0
STALL = 1
SLACK = 2


class State(NamedTuple):
    """Solver state of one arm (or, batched, of B arms with a leading axis), updated in place.

    Attributes:
        b: (N, 3) chords, mm.
        psi: (N, 3) FK circle angles, rad (warm start of the next FK).
        T: (3,) tendon tensions, model units per mm.
        mode: (3,) int64 tendon modes (TAUT, STALL, SLACK).
    """

    b: np.ndarray
    psi: np.ndarray
    T: np.ndarray
    mode: np.ndarray


class Outcome(NamedTuple):
    """Per-arm results of :func:`solve_many` (filled in place).

    Attributes:
        converged: (B,) bool.
        iterations: (B,) int64 Newton iterations over all increments.
        energy: (B,) potential energy, model units.
        stats: (B, 2) int64 line-search trials and active-set passes (diagnostics).
    """

    converged: np.ndarray
    iterations: np.ndarray
    energy: np.ndarray
    stats: np.ndarray


# Reference counting. numba increments and decrements an array's reference count (an atomic
# operation) whenever it binds the array to a variable: every array argument of an (inlined)
# helper, every array taken out of a tuple. Split into small helpers, the Newton loop did ~25 %
# more of these than the single-file kernels (counted with NUMBA_DEBUG_NRT=1), which cost ~5 % of
# the solve time (benchmarks/bench_model_ab.py). :func:`newton_equilibrium` and
# :func:`_active_set` are therefore compiled without reference counting (``_nrt=False``, a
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
        ws: (21, 4) float scratch of :func:`_active_set`.
        iw: (6,) int64 scratch of :func:`_active_set`.
    """

    G: np.ndarray
    H: np.ndarray
    r: np.ndarray
    free: np.ndarray
    Hinv_rhs: np.ndarray
    Tn: np.ndarray
    ws: np.ndarray
    iw: np.ndarray


class Trial(NamedTuple):
    """The Newton step and the line-search trial along it.

    Attributes:
        step: (N, 3) Newton step, mm.
        bt: (N, 3) trial chords, mm.
        psit: (N, 3) trial FK angles, rad.
        lint: (N, L_LEN) joint-term linearisation at the trial.
    """

    step: np.ndarray
    bt: np.ndarray
    psit: np.ndarray
    lint: np.ndarray


class Work(NamedTuple):
    """Work arrays of :func:`newton_equilibrium` for an N-module arm (see :func:`_workspace`).

    :func:`solve_one` allocates one for all the increments of its solve: no array is read
    before the increment that reads it has written it, except ``nopin``, which is never
    written.
    """

    md: Model             # the Newton model and its active set
    tr: Trial             # step and line-search trial
    cvec: np.ndarray      # (3,) N b_ini - d: right-hand side of the tendon constraints
    lin: np.ndarray       # (N, L_LEN) joint-term linearisation at b
    Hj: np.ndarray        # (3, 3) one module's joint-term Hessian
    nopin: np.ndarray     # (N, 3) bool, all False
    pin: np.ndarray       # (N, 3) bool: chord held at its bound for this step
    T0: np.ndarray        # (3,) saved tensions
    mode0: np.ndarray     # (3,) int64 saved modes
    W: np.ndarray         # (W_ROWS, 3) module work array
    XH: np.ndarray        # (X_ROWS, 3) Hessian work array


@njit(cache=True)
def _workspace(N):
    md = Model(np.zeros((N, 3)), np.zeros((N, 3, 3)), np.zeros(3),
               np.zeros((N, 3), dtype=np.bool_), np.zeros((N, 3, 4)), np.zeros(3),
               np.zeros((21, 4)), np.zeros(6, dtype=np.int64))
    tr = Trial(np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, L_LEN)))
    return Work(md, tr, np.zeros(3), np.zeros((N, L_LEN)), np.zeros((3, 3)),
                np.zeros((N, 3), dtype=np.bool_), np.zeros((N, 3), dtype=np.bool_),
                np.zeros(3), np.zeros(3, dtype=np.int64), np.zeros((W_ROWS, 3)),
                np.zeros((X_ROWS, 3)))


# ---------------------------------------------------------------------------------------------
# small dense linear algebra
# ---------------------------------------------------------------------------------------------


@njit(cache=True, inline='always')
def _chol_solve_shift(Hm, rhs_cols, ncols, out, L, y):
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
    for c in range(ncols):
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
    return delta


@njit(cache=True, inline='always')
def _small_solve(M, rhs, idx, n, out, A):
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


# ---------------------------------------------------------------------------------------------
# merit, KKT test, active set
# ---------------------------------------------------------------------------------------------


@njit(cache=True)
def _merit(energy, b, cvec, Fl):
    """Exact merit ``E + F_l sum_k max(0, (A b - c)_k)``."""
    m = energy
    for k in range(3):
        r = -cvec[k]
        for j in range(b.shape[0]):
            r += b[j, k]
        if r > 0:
            m += Fl * r
    return m


@njit(cache=True, inline='always')
def _kkt(G, r, T, mode, free):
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


@njit(cache=True, inline='always')
def _is_free(bjk, gt, pinned, b_ini, b_min):
    """Whether a chord is free: not pinned, and not at a bound that its multiplier holds it on.

    ``gt`` is the chord's Lagrangian gradient ``G + T`` of its face.
    """
    bnd_eps = 1e-12 * b_ini
    at_up = bjk >= b_ini - bnd_eps
    at_lo = bjk <= b_min + bnd_eps
    return not ((at_up and gt < 0.0) or (at_lo and gt > 0.0) or pinned)


@njit(cache=True, _nrt=False)   # no reference counting: see the note above Model
def _active_set(b, T, mode, md, pin, prm, stats):
    """Tendon modes, chord activity and multipliers for the Newton model at ``b``.

    A few passes until the modes are consistent, for the model (``md.G``, ``md.H``) with the
    tendon residuals ``md.r``. ``T`` receives the (clamped) multipliers, ``mode`` and
    ``md.free`` are updated, ``md.Hinv_rhs[j]`` = H_F^-1 [G_F, e_1, e_2, e_3] of the final
    pass. The chords marked in ``pin`` (N, 3) bool are held at their bound whatever their
    multiplier sign (for the step only; the KKT test passes an all-False ``pin``).

    Returns:
        ``(ok, consistent)``: ok False when the Schur complement is singular.
    """
    G, H, r, free, Hinv_rhs, Tn, ws, iw = md
    N = b.shape[0]
    b_ini = prm[P_BINI]
    b_min = prm[P_BMIN]
    Fl = prm[P_FL]
    tolk = prm[P_TOLK]
    tolf = prm[P_TOLF]
    bnd_eps = 1e-12 * b_ini
    X = ws[0:3]
    Hm = ws[3:6, 0:3]
    rhs = ws[6:9]
    M = ws[9:12, 0:3]
    L = ws[12:15, 0:3]
    A = ws[15:18]
    qv = ws[18, 0:3]
    rhs3 = ws[19, 0:3]
    y = ws[20, 0:3]
    nfree = iw[0:3]
    idx = iw[3:6]
    for k in range(3):
        Tn[k] = T[k]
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
                free[j, k] = _is_free(b[j, k], G[j, k] + Tn[k], pin[j, k], b_ini, b_min)
        # per-module Newton solves: H_F^{-1} [G_F, e_1, e_2, e_3]
        for j in range(N):
            for p in range(3):
                for q in range(3):
                    Hm[p, q] = H[j, p, q] if (free[j, p] and free[j, q]) else 0.0
                if not free[j, p]:
                    Hm[p, p] = 1.0
                rhs[p, 0] = G[j, p] if free[j, p] else 0.0
                for q in range(3):
                    rhs[p, 1 + q] = 1.0 if (free[j, p] and p == q) else 0.0
            _chol_solve_shift(Hm, rhs, 4, X, L, y)
            for p in range(3):
                for q in range(4):
                    Hinv_rhs[j, p, q] = X[p, q]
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
            if not _small_solve(M, rhs3, idx, nt, Tn, A):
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
                if _is_free(b[j, k], G[j, k] + Tn[k], pin[j, k], b_ini, b_min) != free[j, k]:
                    changed = True
        if not changed:
            consistent = True
            break
    for k in range(3):
        if mode[k] == TAUT:
            Tn[k] = min(max(Tn[k], 0.0), Fl)
        T[k] = Tn[k]
    return True, consistent


# ---------------------------------------------------------------------------------------------
# pieces of a Newton iteration
# ---------------------------------------------------------------------------------------------


@njit(cache=True, inline='always')
def _gradient(b, s, lin, G, b_ini):
    """Total energy at ``b`` and its gradient into ``G`` (N, 3) (joint terms from ``lin``)."""
    energy = 0.0
    for j in range(b.shape[0]):
        energy += lin[j, L_E]
        for k in range(3):
            g2, d1, _ = gamma_sq_derivs(b[j, k], b_ini)
            energy += 0.5 * s[j, k] * g2
            G[j, k] = lin[j, L_G + k] + 0.5 * s[j, k] * d1
    return energy


@njit(cache=True, inline='always')
def _residuals(b, cvec, r):
    """Tendon residuals ``r = A b - c`` (mm)."""
    for k in range(3):
        r[k] = -cvec[k]
        for j in range(b.shape[0]):
            r[k] += b[j, k]


@njit(cache=True, inline='always')
def _hessian(b, psi, s, arm, lin, H, Hj, XH):
    """Total Hessian at ``b`` into ``H`` (N, 3, 3), block diagonal.

    ``lin`` holds the joint angles of the gradient pass at ``b``; ``Hj`` (3, 3) and ``XH``
    (X_ROWS, 3) are work arrays. Returns False if it fails.
    """
    tabs, chir, prm = arm
    b_ini = prm[P_BINI]
    for j in range(b.shape[0]):
        if not joint_hessian(b, psi, j, tabs, chir[j], prm, lin, Hj, XH):
            return False
        for k in range(3):
            _, _, d2 = gamma_sq_derivs(b[j, k], b_ini)
            for q in range(3):
                H[j, k, q] = Hj[k, q]
            H[j, k, k] += 0.5 * s[j, k] * d2
    return True


@njit(cache=True, inline='always')
def _newton_step(b, T, mode, md, pin, step, prm, stats):
    """Newton step into ``step`` (N, 3) from the active set of the last :func:`_active_set`.

    A free chord at a bound whose step points out of the box would be clipped, and the clipped
    step is in general no descent direction (the line search then stalls): such chords are
    held at the bound for this step and the step recomputed (up to three rounds). Returns
    False when the active set fails.
    """
    N = b.shape[0]
    b_ini = prm[P_BINI]
    b_min = prm[P_BMIN]
    bnd_eps = 1e-12 * b_ini
    free = md.free
    Hinv_rhs = md.Hinv_rhs
    for j in range(N):
        for k in range(3):
            pin[j, k] = False
    for rnd in range(4):
        for j in range(N):
            for p in range(3):
                if free[j, p]:
                    acc = Hinv_rhs[j, p, 0]
                    for q in range(3):
                        acc += Hinv_rhs[j, p, 1 + q] * T[q]
                    step[j, p] = -acc
                else:
                    step[j, p] = 0.0
        if rnd == 3:
            break
        out = False
        for j in range(N):
            for p in range(3):
                if free[j, p] and ((step[j, p] > 0.0 and b[j, p] >= b_ini - bnd_eps)
                                   or (step[j, p] < 0.0 and b[j, p] <= b_min + bnd_eps)):
                    pin[j, p] = True
                    out = True
        if not out:
            break
        ok, _ = _active_set(b, T, mode, md, pin, prm, stats)
        if not ok:
            return False
    return True


@njit(cache=True, inline='always')
def _ratio_test(step, r, mode):
    """Largest step before a STALL/SLACK tendon's residual crosses zero (it becomes TAUT).

    Returns:
        ``(alpha_max, hit)``: the step fraction (<= 1) and the tendon that limits it (-1: none).
    """
    alpha_max = 1.0
    hit = -1
    for k in range(3):
        if mode[k] == TAUT:
            continue
        dr = 0.0
        for j in range(step.shape[0]):
            dr += step[j, k]
        if mode[k] == STALL and r[k] + dr < 0.0 and dr < 0.0:
            al = max(r[k], 0.0) / (-dr)
            if al < alpha_max:
                alpha_max = al
                hit = k
        elif mode[k] == SLACK and r[k] + dr > 0.0 and dr > 0.0:
            al = max(-r[k], 0.0) / dr
            if al < alpha_max:
                alpha_max = al
                hit = k
    return alpha_max, hit


@njit(cache=True, inline='always')
def _box_limit(b, step, prm):
    """Largest step fraction keeping every chord in its box (the first bound reached)."""
    b_ini = prm[P_BINI]
    b_min = prm[P_BMIN]
    bnd_eps = 1e-12 * b_ini
    alpha_box = 1e300
    for j in range(b.shape[0]):
        for p in range(3):
            sp_ = step[j, p]
            if sp_ > 0.0:
                dist = b_ini - b[j, p]
                if dist > bnd_eps and dist < alpha_box * sp_:
                    alpha_box = dist / sp_
            elif sp_ < 0.0:
                dist = b[j, p] - b_min
                if dist > bnd_eps and dist < -alpha_box * sp_:
                    alpha_box = dist / (-sp_)
    return alpha_box


@njit(cache=True, inline='always')
def _line_search(b, psi, s, arm, lin, tr, cvec, W, energy, alpha_max, alpha_box, stats):
    """Backtracking on the exact merit along ``tr.step``; trial FK from the tangent prediction.

    The first trial is the projected (clipped) step; if it fails and clipping was involved, the
    next trial stops where the first chord reaches its bound (an unclipped Newton direction,
    which descends), so a chord near its bound cannot stall the search; then halving. The
    accepted trial is left in ``tr.bt``, ``tr.psit`` and ``tr.lint``; ``lin`` is the
    linearisation at ``b``, ``cvec`` the tendon right-hand side, ``W`` a module work array.

    Returns:
        ``(accepted, alpha)``.
    """
    tabs, chir, prm = arm
    b_ini = prm[P_BINI]
    b_min = prm[P_BMIN]
    Fl = prm[P_FL]
    step, bt, psit, lint = tr
    N = b.shape[0]
    m0 = _merit(energy, b, cvec, Fl)
    alpha = alpha_max
    for ls in range(30):
        stats[0] += 1
        for j in range(N):
            for k in range(3):
                v = b[j, k] + alpha * step[j, k]
                bt[j, k] = min(max(v, b_min), b_ini)
        ok = True
        et = 0.0
        for j in range(N):
            for k in range(3):
                acc = psi[j, k]
                for q in range(3):
                    acc += lin[j, L_DP + 3 * k + q] * (bt[j, q] - b[j, q])
                psit[j, k] = acc
            ok, e = joint_eval(bt, psit, psi, j, tabs, chir[j], prm, True, lint, W)
            if not ok:
                break
            lint[j, L_E] = e
            et += e
            for k in range(3):
                g2, _, _ = gamma_sq_derivs(bt[j, k], b_ini)
                et += 0.5 * s[j, k] * g2
        if ok and _merit(et, bt, cvec, Fl) <= m0 + 1e-12 * (1.0 + abs(m0)):
            return True, alpha
        if ls == 0 and alpha_box < alpha:
            alpha = alpha_box
        else:
            alpha *= 0.5
    return False, alpha


@njit(cache=True, inline='always')
def _accept(b, psi, lin, tr):
    """Make the accepted trial the current iterate; returns the largest step component (mm)."""
    step, bt, psit, lint = tr
    smax = 0.0
    for j in range(b.shape[0]):
        for m in range(L_LEN):
            lin[j, m] = lint[j, m]
        for k in range(3):
            b[j, k] = bt[j, k]
            psi[j, k] = psit[j, k]
            smax = max(smax, abs(step[j, k]))
    return smax


# ---------------------------------------------------------------------------------------------
# equilibrium at one displacement, continuation, batch
# ---------------------------------------------------------------------------------------------


@njit(cache=True, _nrt=False)   # no reference counting: see the note above Model
def newton_equilibrium(st, s, d, arm, stats, wk):
    """Equilibrium at displacements ``d`` from the nearby state ``st``, in place.

    Every iterate carries the analytic gradient of the energy (computed with the FK, also at
    line-search trials). The KKT conditions are checked at every iterate: first with the
    Hessian of the previous iterate (any multipliers that pass the test certify first-order
    optimality; at an optimum they do not depend on the Hessian used), and only if that test
    fails is the exact Hessian evaluated at the iterate, the active set recomputed from the
    modes the iterate started with, the test repeated and a Newton step taken. After a small
    full Newton step (< ``H_REUSE_STEP``) the previous Hessian and its active set serve for the
    next step instead. Converged is returned only from a passed test.

    Chord bounds: a free chord at a bound whose Newton step points out of the box is held at
    the bound for that step (:func:`_newton_step`), and when the first, projected trial step is
    rejected the next trial stops at the first bound reached (:func:`_line_search`).

    Args:
        st: :class:`State` of one arm (b, psi, T, mode), updated in place.
        s: (N, 3) VSJ stiffness.
        d: (3,) tendon displacements, mm.
        arm: the arm's :class:`~origami_ros.model.layout.Arm`.
        stats: (2,) int64 counters (line-search trials, active-set passes).
        wk: :class:`Work` of an N-module arm (from :func:`_workspace`; its contents on entry
            do not matter).

    Returns:
        ``(converged, iterations, energy)``.
    """
    b, psi, T, mode = st
    tabs, chir, prm = arm
    N = b.shape[0]
    b_ini = prm[P_BINI]
    tolk = prm[P_TOLK]
    tolf = prm[P_TOLF]
    max_iter = int(prm[P_MAXIT])
    md = wk.md
    tr = wk.tr
    G = md.G
    r = md.r
    free = md.free
    cvec = wk.cvec
    lin = wk.lin
    nopin = wk.nopin
    T0 = wk.T0
    mode0 = wk.mode0
    W = wk.W
    psit = tr.psit
    for k in range(3):
        cvec[k] = N * b_ini - d[k]
    # make the state consistent: FK, energy and gradient at the start
    for j in range(N):
        for k in range(3):
            psit[j, k] = psi[j, k]
    for j in range(N):
        ok, lin[j, L_E] = joint_eval(b, psi, psit, j, tabs, chir[j], prm, True, lin, W)
        if not ok:
            return False, 0, 0.0
    have_H = False
    reuse_ok = False
    energy = 0.0
    for it in range(max_iter):
        energy = _gradient(b, s, lin, G, b_ini)
        _residuals(b, cvec, r)
        # ---- KKT check with the previous iterate's Hessian ------------------------------
        reuse = False
        if have_H:
            for k in range(3):
                T0[k] = T[k]
                mode0[k] = mode[k]
            ok, consistent = _active_set(b, T, mode, md, nopin, prm, stats)
            if ok and consistent:
                stat, feas = _kkt(G, r, T, mode, free)
                if stat <= tolk and feas <= tolf:
                    return True, it, energy
            if ok and reuse_ok:
                reuse = True
            else:
                for k in range(3):
                    T[k] = T0[k]
                    mode[k] = mode0[k]
        if not reuse:
            # ---- Hessian at this iterate, active set, KKT check -------------------------
            if not _hessian(b, psi, s, arm, lin, md.H, wk.Hj, wk.XH):
                return False, it, energy
            have_H = True
            ok, converged_pass = _active_set(b, T, mode, md, nopin, prm, stats)
            if not ok:
                return False, it, energy
            stat, feas = _kkt(G, r, T, mode, free)
            if converged_pass and stat <= tolk and feas <= tolf:
                return True, it, energy
        # ---- Newton step, ratio test, line search -----------------------------------------
        if not _newton_step(b, T, mode, md, wk.pin, tr.step, prm, stats):
            return False, it, energy
        alpha_max, hit = _ratio_test(tr.step, r, mode)
        alpha_box = _box_limit(b, tr.step, prm)
        accepted, alpha = _line_search(b, psi, s, arm, lin, tr, cvec, W, energy, alpha_max,
                                       alpha_box, stats)
        if not accepted:
            return False, it, energy
        smax = _accept(b, psi, lin, tr)
        # a small full step: the next iterate may keep this Hessian (chord Newton step)
        reuse_ok = alpha == 1.0 and hit < 0 and smax < H_REUSE_STEP
        if hit >= 0 and alpha == alpha_max:
            mode[hit] = TAUT
        # residual-driven mode fixes after the step
        for k in range(3):
            rr = -cvec[k]
            for j in range(N):
                rr += b[j, k]
            if mode[k] == STALL and rr < -tolf:
                mode[k] = TAUT
            elif mode[k] == SLACK and rr > tolf:
                mode[k] = TAUT
    return False, max_iter, energy


@njit(cache=True)
def solve_one(st, d_from, d_to, s, arm, stats):
    """Quasi-static continuation from the state at ``d_from`` to ``d_to`` (``st`` in place).

    The straight path of displacements is cut into increments of at most ``substep_mm`` per
    tendon; an increment whose Newton solve fails is retried in halves (down to 1/64 of it)
    from the last converged state, so the branch is followed rather than jumped.

    Args:
        st: :class:`State` of one arm at ``d_from``.
        d_from: (3,) displacements of the start state, mm.
        d_to: (3,) target displacements, mm.
        s: (N, 3) VSJ stiffness.
        arm: the arm's :class:`~origami_ros.model.layout.Arm`.
        stats: (2,) int64 counters.

    Returns:
        ``(converged, total iterations, energy)``.
    """
    b, psi, T, mode = st
    wk = _workspace(b.shape[0])
    sub = arm.prm[P_SUB]
    span = 0.0
    for k in range(3):
        span = max(span, abs(d_to[k] - d_from[k]))
    n = max(1, int(math.ceil(span / sub - 1e-9)))
    dt_max = 1.0 / n
    dt_min = dt_max / 64.0
    d = np.empty(3)
    b_s = b.copy()
    psi_s = psi.copy()
    T_s = T.copy()
    mode_s = mode.copy()
    total = 0
    energy = 0.0
    t = 0.0
    dt = dt_max
    while t < 1.0 - 1e-12:
        t_try = min(1.0, t + dt)
        for k in range(3):
            d[k] = d_from[k] + t_try * (d_to[k] - d_from[k])
        b_s[:] = b
        psi_s[:] = psi
        T_s[:] = T
        mode_s[:] = mode
        ok, its, e = newton_equilibrium(st, s, d, arm, stats, wk)
        total += its
        if ok:
            t = t_try
            energy = e
            dt = min(dt * 2.0, dt_max)
        else:
            b[:] = b_s
            psi[:] = psi_s
            T[:] = T_s
            mode[:] = mode_s
            dt *= 0.5
            if dt < dt_min:
                return False, total, energy
    return True, total, energy


# The batch loops bind their output arrays from ``out`` one attribute per statement, before the
# loop: bound by a tuple assignment (``conv, iters, ... = out`` or ``= out.a, out.b``), or
# written through ``out`` in an inlined helper, the prange loop's results never reached the
# caller's arrays (numba 0.68; test_model checks every result field of solve_batch).


@njit(cache=True, parallel=True)
def solve_many(st, d_from, d_to, s, arm, out):
    """Batched :func:`solve_one` over the leading axis, in parallel.

    Args:
        st: batched :class:`State` (b (B, N, 3), psi (B, N, 3), T (B, 3), mode (B, 3)), in place.
        d_from: (B, 3) displacements of the start states, mm.
        d_to: (B, 3) target displacements, mm.
        s: (B, N, 3) VSJ stiffness.
        arm: the arm's :class:`~origami_ros.model.layout.Arm`.
        out: :class:`Outcome` receiving the per-arm results.
    """
    b, psi, T, mode = st
    conv = out.converged
    iters = out.iterations
    energy = out.energy
    stats = out.stats
    for i in prange(b.shape[0]):
        c, it, e = solve_one(State(b[i], psi[i], T[i], mode[i]), d_from[i], d_to[i], s[i], arm,
                             stats[i])
        conv[i] = c
        iters[i] = it
        energy[i] = e


@njit(cache=True, parallel=True)
def solve_many_each(st, d_from, d_to, s, arm, out):
    """:func:`solve_many` with one parameter vector per arm: ``arm.prm`` is (B, N_PARAMS).

    Used where arms differ in a physical parameter (the force limit or ``kappa`` of domain
    randomisation); geometry entries must be the same for all arms (``tabs`` is shared).
    """
    b, psi, T, mode = st
    tabs, chir, prm = arm
    conv = out.converged
    iters = out.iterations
    energy = out.energy
    stats = out.stats
    for i in prange(b.shape[0]):
        c, it, e = solve_one(State(b[i], psi[i], T[i], mode[i]), d_from[i], d_to[i], s[i],
                             Arm(tabs, chir, prm[i]), stats[i])
        conv[i] = c
        iters[i] = it
        energy[i] = e
