"""Step length of the Newton solver: ratio test, box limit, backtracking on the exact merit.

The merit is ``Phi(b) = E(b) + F_l sum_k max(0, (A b - c)_k)``; every trial gets FK + energy +
gradient in one pass, its FK warm-started from the tangent prediction
``psi + dpsi/db (b_trial - b)``.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .active_set import SLACK, STALL, TAUT
from .energy import gamma_sq_derivs, joint_eval
from .layout import FASTMATH, K_B, K_PSI, L_DP, L_E, L_LEN, P_BINI, P_BMIN, P_FL, Arm


class Trial(NamedTuple):
    """The Newton step and the line-search trial along it.

    Attributes:
        step: (N, 3) Newton step, mm.
        bt: (N, 3) trial chords, mm.
        psit: (N, 3) trial FK angles, rad.
        lint: (N, L_LEN) joint-term linearisation at the trial.
        gamt: (N, 3, 3) the VSJ terms at the trial chords (:func:`gamma_sq_derivs`: gamma^2
            and its two derivatives), kept for the iterate the trial becomes.
    """

    step: np.ndarray
    bt: np.ndarray
    psit: np.ndarray
    lint: np.ndarray
    gamt: np.ndarray


@njit(cache=True, fastmath=FASTMATH)
def merit(energy: float, b: np.ndarray, cvec: np.ndarray, Fl: float) -> float:
    """Exact merit ``E + F_l sum_k max(0, (A b - c)_k)``."""
    m = energy
    for k in range(3):
        r = -cvec[k]
        for j in range(b.shape[0]):
            r += b[j, k]
        if r > 0:
            m += Fl * r
    return m


@njit(cache=True, fastmath=FASTMATH, inline='always')
def ratio_test(step: np.ndarray, r: np.ndarray, mode: np.ndarray) -> tuple[float, int]:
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


@njit(cache=True, fastmath=FASTMATH, inline='always')
def box_limit(b: np.ndarray, step: np.ndarray, prm: np.ndarray) -> float:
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


@njit(cache=True, fastmath=FASTMATH, inline='always')
def line_search(b: np.ndarray, psi: np.ndarray, s: np.ndarray, arm: Arm, lin: np.ndarray,
                tr: Trial, cvec: np.ndarray, XH: np.ndarray, energy: float, alpha_max: float,
                alpha_box: float, stats: np.ndarray) -> tuple[bool, float]:
    """Backtracking on the exact merit along ``tr.step``; trial FK from the tangent prediction.

    The first trial is the projected (clipped) step; if it fails and clipping was involved, the
    next trial stops where the first chord reaches its bound (an unclipped Newton direction,
    which descends), so a chord near its bound cannot stall the search; then halving. The
    accepted trial is left in ``tr.bt``, ``tr.psit`` and ``tr.lint``; ``lin`` is the
    linearisation at ``b``, ``cvec`` the tendon right-hand side, ``XH`` (N, >= W_ROWS, 3) the
    modules' work arrays (each trial's FK, energy and gradient of module j in ``XH[j]``).

    Returns:
        ``(accepted, alpha)``.
    """
    tabs, chir, prm = arm
    b_ini = prm[P_BINI]
    b_min = prm[P_BMIN]
    Fl = prm[P_FL]
    step, bt, psit, lint, gamt = tr
    N = b.shape[0]
    m0 = merit(energy, b, cvec, Fl)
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
            ok, e = joint_eval(bt, psit, psi, j, tabs, chir[j], prm, True, lint, XH[j])
            if not ok:
                break
            lint[j, L_E] = e
            et += e
            for k in range(3):
                g2, d1, d2 = gamma_sq_derivs(bt[j, k], b_ini)
                gamt[j, k, 0] = g2
                gamt[j, k, 1] = d1
                gamt[j, k, 2] = d2
                et += 0.5 * s[j, k] * g2
        if ok and merit(et, bt, cvec, Fl) <= m0 + 1e-12 * (1.0 + abs(m0)):
            return True, alpha
        if ls == 0 and alpha_box < alpha:
            alpha = alpha_box
        else:
            alpha *= 0.5
    return False, alpha


@njit(cache=True, fastmath=FASTMATH, inline='always')
def accept(b: np.ndarray, psi: np.ndarray, lin: np.ndarray, gam: np.ndarray,
           tr: Trial) -> float:
    """Make the accepted trial the current iterate; returns the largest step component (mm).

    ``lin`` (N, K_LEN) is the state's carried linearisation: its key follows the iterate (its
    chirality and parameter columns were set at the solve's start). ``gam`` (N, 3, 3)
    receives the trial's VSJ terms.
    """
    step, bt, psit, lint, gamt = tr
    smax = 0.0
    for j in range(b.shape[0]):
        for m in range(L_LEN):
            lin[j, m] = lint[j, m]
        for k in range(3):
            b[j, k] = bt[j, k]
            psi[j, k] = psit[j, k]
            lin[j, K_B + k] = bt[j, k]     # the key of the carried terms (layout.K_*)
            lin[j, K_PSI + k] = psit[j, k]
            smax = max(smax, abs(step[j, k]))
            for q in range(3):
                gam[j, k, q] = gamt[j, k, q]
    return smax

