"""Newton kernel: the equilibrium at one displacement from a nearby state (active-set Newton).

Cost per Newton iteration: every iterate, line-search trials included, gets FK + energy +
gradient in one pass (:mod:`~origami_ros.model.line_search`); convergence is tested at every
iterate, first with the previous iterate's Hessian, and only when that fails is the Hessian
evaluated there (:func:`hessian`), unless the last step was a small full Newton step
(< ``H_REUSE_STEP``), after which the previous Hessian serves for one more step. A solve is
reported converged only after a passed test. Constraint handling is in
:mod:`~origami_ros.model.active_set`, the continuation and the batch in
:mod:`~origami_ros.model.solver`.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numba import njit

from .active_set import SLACK, STALL, TAUT, Model, active_set, kkt
from .energy import gamma_sq_derivs, joint_eval
from .hessian import joint_hessian, joint_hessian_framed
from .layout import (
    F_B,
    F_O,
    F_OK,
    F_PSI,
    F_QR,
    FASTMATH,
    K_B,
    K_CHIR,
    K_OK,
    K_PRM,
    K_PSI,
    KEY_PRM,
    L_E,
    L_G,
    L_LEN,
    P_BINI,
    P_BMIN,
    P_MAXIT,
    P_TOLF,
    P_TOLK,
    W_O,
    W_Q,
    X_ROWS,
    Arm,
)
from .line_search import Trial, accept, box_limit, line_search, ratio_test

if TYPE_CHECKING:  # solver.py imports this module
    from .solver import State

H_REUSE_STEP = 0.2   # mm, after a full Newton step smaller than this the next keeps its Hessian


class Work(NamedTuple):
    """Work arrays of :func:`newton_equilibrium` for an N-module arm (see :func:`workspace`).

    :func:`solve_one` allocates one for all the increments of its solve: no array is read
    before the increment that reads it has written it, except ``nopin``, which is never
    written. The linearisation at the current chords is part of the state (``State.lin``).
    """

    md: Model             # the Newton model and its active set
    tr: Trial             # step and line-search trial
    cvec: np.ndarray      # (3,) N b_ini - d: right-hand side of the tendon constraints
    Hj: np.ndarray        # (3, 3) one module's joint-term Hessian
    nopin: np.ndarray     # (N, 3) bool, all False
    pin: np.ndarray       # (N, 3) bool: chord held at its bound for this step
    T0: np.ndarray        # (3,) saved tensions
    mode0: np.ndarray     # (3,) int64 saved modes
    XH: np.ndarray        # (N, X_ROWS, 3) per module: joint_eval's work array (its first
                          # W_ROWS rows), then joint_hessian's at the same point
    geo: np.ndarray       # (N,) bool: XH[j] holds the circle points and top frame at the
                          # iterate's b[j], psi[j] (joint_hessian_framed may take them)
    gam: np.ndarray       # (N, 3, 3) gamma_sq_derivs of the iterate's chords


@njit(cache=True, fastmath=FASTMATH)
def workspace(N: int) -> Work:
    """The :class:`Work` arrays of :func:`newton_equilibrium` for an N-module arm (zeroed)."""
    md = Model(np.zeros((N, 3)), np.zeros((N, 3, 3)), np.zeros(3),
               np.zeros((N, 3), dtype=np.bool_), np.zeros((N, 3, 4)), np.zeros(3),
               np.zeros((21, 4)), np.zeros(6, dtype=np.int64), np.zeros((N, 3, 3)),
               np.zeros((N, 3), dtype=np.bool_), np.zeros(N, dtype=np.bool_),
               np.zeros(N, dtype=np.bool_))
    tr = Trial(np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, 3)), np.zeros((N, L_LEN)),
               np.zeros((N, 3, 3)))
    return Work(md, tr, np.zeros(3), np.zeros((3, 3)),
                np.zeros((N, 3), dtype=np.bool_), np.zeros((N, 3), dtype=np.bool_),
                np.zeros(3), np.zeros(3, dtype=np.int64), np.zeros((N, X_ROWS, 3)),
                np.zeros(N, dtype=np.bool_), np.zeros((N, 3, 3)))


@njit(cache=True, fastmath=FASTMATH, inline='always')
def gradient(b: np.ndarray, s: np.ndarray, lin: np.ndarray, gam: np.ndarray,
             G: np.ndarray) -> float:
    """Total energy at ``b`` and its gradient into ``G`` (N, 3).

    Joint terms from ``lin``, the VSJ terms from ``gam`` (N, 3, 3), :func:`gamma_sq_derivs`
    of ``b``.
    """
    energy = 0.0
    for j in range(b.shape[0]):
        energy += lin[j, L_E]
        for k in range(3):
            g2 = gam[j, k, 0]
            d1 = gam[j, k, 1]
            energy += 0.5 * s[j, k] * g2
            G[j, k] = lin[j, L_G + k] + 0.5 * s[j, k] * d1
    return energy


@njit(cache=True, fastmath=FASTMATH, inline='always')
def carried(b: np.ndarray, psi: np.ndarray, lin: np.ndarray, j: int, c: int,
            prm: np.ndarray) -> bool:
    """Whether ``lin[j]`` holds the joint terms at ``b[j]``, ``psi[j]`` (its key, layout.K_*)."""
    if lin[j, K_OK] != 1.0 or lin[j, K_CHIR] != c:
        return False
    for k in range(3):
        if lin[j, K_B + k] != b[j, k] or lin[j, K_PSI + k] != psi[j, k]:
            return False
    for m in range(len(KEY_PRM)):
        if lin[j, K_PRM + m] != prm[KEY_PRM[m]]:
            return False
    return True


@njit(cache=True, fastmath=FASTMATH, inline='always')
def take_frames(b: np.ndarray, psi: np.ndarray, frm: np.ndarray, j: int, X: np.ndarray) -> bool:
    """Copy ``frm[j]``'s circle points and top frame into ``X`` if its key is ``b[j]``, ``psi[j]``.

    ``frm`` (N, F_LEN) is the state's carried frame rows (layout.F_*). Returns whether it did.
    """
    if frm[j, F_OK] != 1.0:
        return False
    for k in range(3):
        if frm[j, F_B + k] != b[j, k] or frm[j, F_PSI + k] != psi[j, k]:
            return False
    for r in range(9):
        for i in range(3):
            X[W_Q + r, i] = frm[j, F_QR + 3 * r + i]
    for i in range(3):
        X[W_O, i] = frm[j, F_O + i]
    return True


@njit(cache=True, fastmath=FASTMATH, inline='always')
def keep_frames(b: np.ndarray, psi: np.ndarray, frm: np.ndarray, XH: np.ndarray,
                geo: np.ndarray) -> None:
    """Store each module's circle points and top frame (``XH[j]``, where ``geo[j]``) in ``frm``."""
    for j in range(b.shape[0]):
        if not geo[j]:
            frm[j, F_OK] = 0.0
            continue
        X = XH[j]
        for r in range(9):
            for i in range(3):
                frm[j, F_QR + 3 * r + i] = X[W_Q + r, i]
        for i in range(3):
            frm[j, F_O + i] = X[W_O, i]
        for k in range(3):
            frm[j, F_B + k] = b[j, k]
            frm[j, F_PSI + k] = psi[j, k]
        frm[j, F_OK] = 1.0


@njit(cache=True, fastmath=FASTMATH, inline='always')
def residuals(b: np.ndarray, cvec: np.ndarray, r: np.ndarray) -> None:
    """Tendon residuals ``r = A b - c`` (mm)."""
    for k in range(3):
        r[k] = -cvec[k]
        for j in range(b.shape[0]):
            r[k] += b[j, k]


@njit(cache=True, fastmath=FASTMATH, inline='always')
def hessian(b: np.ndarray, psi: np.ndarray, s: np.ndarray, arm: Arm, lin: np.ndarray,
            gam: np.ndarray, H: np.ndarray, hok: np.ndarray, Hj: np.ndarray, XH: np.ndarray,
            geo: np.ndarray) -> bool:
    """Total Hessian at ``b`` into ``H`` (N, 3, 3), block diagonal.

    ``lin`` holds the joint angles of the gradient pass at ``b``, ``gam`` (N, 3, 3) the VSJ
    terms of ``b`` (:func:`gamma_sq_derivs`); ``hok`` (N,) is
    :class:`~origami_ros.model.active_set.Model`'s flag of a factor of ``H`` (cleared);
    ``Hj`` (3, 3) is a work array, ``XH`` (N, X_ROWS, 3) the modules' work arrays, whose
    circle points and top frame serve where ``geo`` says they are at ``b``, ``psi``
    (:func:`~origami_ros.model.hessian.joint_hessian_framed`). Returns False if it fails.
    """
    tabs, chir, prm = arm
    for j in range(b.shape[0]):
        hok[j] = False   # active_set's factor of this block is no longer H's
        if geo[j]:
            if not joint_hessian_framed(b, j, tabs, chir[j], prm, lin, Hj, XH[j]):
                return False
        elif not joint_hessian(b, psi, j, tabs, chir[j], prm, lin, Hj, XH[j]):
            return False
        geo[j] = True
        for k in range(3):
            d2 = gam[j, k, 2]
            for q in range(3):
                H[j, k, q] = Hj[k, q]
            H[j, k, k] += 0.5 * s[j, k] * d2
    return True


@njit(cache=True, fastmath=FASTMATH, inline='always')
def newton_step(b: np.ndarray, T: np.ndarray, mode: np.ndarray, md: Model, pin: np.ndarray,
                step: np.ndarray, prm: np.ndarray, stats: np.ndarray) -> bool:
    """Newton step into ``step`` (N, 3) from the active set of the last :func:`active_set`.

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
        ok, _ = active_set(b, T, mode, md, pin, prm, stats)
        if not ok:
            return False
    return True


# no reference counting: see the note above Model
@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def newton_equilibrium(st: State, s: np.ndarray, d: np.ndarray, arm: Arm, stats: np.ndarray,
                       wk: Work) -> tuple[bool, int, float]:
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
    the bound for that step (:func:`newton_step`), and when the first, projected trial step is
    rejected the next trial stops at the first bound reached (:func:`line_search`).

    Args:
        st: :class:`State` of one arm (b, psi, T, mode, lin), updated in place.
        s: (N, 3) VSJ stiffness.
        d: (3,) tendon displacements, mm.
        arm: the arm's :class:`~origami_ros.model.layout.Arm`.
        stats: (3,) int64 counters (line-search trials, active-set passes, Hessians).
        wk: :class:`Work` of an N-module arm (from :func:`workspace`; its contents on entry
            do not matter).

    Returns:
        ``(converged, iterations, energy)``.
    """
    b, psi, T, mode, lin, frm = st
    tabs, chir, prm = arm
    N = b.shape[0]
    b_ini = prm[P_BINI]
    tolk = prm[P_TOLK]
    tolf = prm[P_TOLF]
    max_iter = int(prm[P_MAXIT])
    md, tr, cvec, Hj, nopin, pin, T0, mode0, XH, geo, gam = wk
    G, r, free = md.G, md.r, md.free
    psit = tr.psit
    for k in range(3):
        cvec[k] = N * b_ini - d[k]
    # make the state consistent: FK, energy and gradient at the start, unless the state
    # carries them for these chords and FK angles (layout.K_*: the same numbers)
    for j in range(N):
        if carried(b, psi, lin, j, chir[j], prm):
            # the circle points and top frame: carried with the terms (the same parameters
            # and chirality, lin's key), or the Hessian computes them
            geo[j] = take_frames(b, psi, frm, j, XH[j])
            continue
        lin[j, K_OK] = 0.0
        for k in range(3):
            psit[j, k] = psi[j, k]
        ok, lin[j, L_E] = joint_eval(b, psi, psit, j, tabs, chir[j], prm, True, lin, XH[j])
        if not ok:
            return False, 0, 0.0
        geo[j] = True
        lin[j, K_OK] = 1.0
        lin[j, K_CHIR] = chir[j]
        for k in range(3):
            lin[j, K_B + k] = b[j, k]
            lin[j, K_PSI + k] = psi[j, k]
        for m in range(len(KEY_PRM)):
            lin[j, K_PRM + m] = prm[KEY_PRM[m]]
    # the VSJ terms of the start chords; later iterates take their trial's (line_search)
    for j in range(N):
        for k in range(3):
            g2, d1, d2 = gamma_sq_derivs(b[j, k], b_ini)
            gam[j, k, 0] = g2
            gam[j, k, 1] = d1
            gam[j, k, 2] = d2
    have_H = False
    reuse_ok = False
    energy = 0.0
    for it in range(max_iter):
        energy = gradient(b, s, lin, gam, G)
        residuals(b, cvec, r)
        # ---- KKT check with the previous iterate's Hessian ------------------------------
        reuse = False
        if have_H:
            for k in range(3):
                T0[k] = T[k]
                mode0[k] = mode[k]
            ok, consistent = active_set(b, T, mode, md, nopin, prm, stats)
            if ok and consistent:
                stat, feas = kkt(G, r, T, mode, free)
                if stat <= tolk and feas <= tolf:
                    keep_frames(b, psi, frm, XH, geo)
                    return True, it, energy
            if ok and reuse_ok:
                reuse = True
            else:
                for k in range(3):
                    T[k] = T0[k]
                    mode[k] = mode0[k]
        if not reuse:
            # ---- Hessian at this iterate, active set, KKT check -------------------------
            stats[2] += 1
            if not hessian(b, psi, s, arm, lin, gam, md.H, md.hok, Hj, XH, geo):
                return False, it, energy
            have_H = True
            ok, converged_pass = active_set(b, T, mode, md, nopin, prm, stats)
            if not ok:
                return False, it, energy
            stat, feas = kkt(G, r, T, mode, free)
            if converged_pass and stat <= tolk and feas <= tolf:
                keep_frames(b, psi, frm, XH, geo)
                return True, it, energy
        # ---- Newton step, ratio test, line search -----------------------------------------
        if not newton_step(b, T, mode, md, pin, tr.step, prm, stats):
            return False, it, energy
        alpha_max, hit = ratio_test(tr.step, r, mode)
        alpha_box = box_limit(b, tr.step, prm)
        accepted, alpha = line_search(b, psi, s, arm, lin, tr, cvec, XH, energy, alpha_max,
                                       alpha_box, stats)
        if not accepted:
            return False, it, energy
        smax = accept(b, psi, lin, gam, tr)
        for j in range(N):
            geo[j] = True     # the accepted trial, the last one evaluated, left them in XH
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

