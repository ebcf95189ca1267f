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

Modules: :mod:`~origami_ros.model.newton` (the Newton kernel at one displacement),
:mod:`~origami_ros.model.line_search` (ratio test, box limit, merit backtracking),
:mod:`~origami_ros.model.active_set` (tendon modes, chord activity, KKT test),
:mod:`~origami_ros.model.dense` (3x3 solves); this module is the continuation and the batch
driver. Energy, gradient and Hessian come from :mod:`origami_ros.model.energy` and
:mod:`origami_ros.model.hessian`; the packed inputs from :mod:`origami_ros.model.layout`. The
public, validating wrapper is :class:`~origami_ros.model.forward.ForwardModel`.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from .active_set import SLACK, STALL, TAUT
from .layout import P_SUB, Arm
from .newton import newton_equilibrium, workspace

__all__ = ['SLACK', 'STALL', 'TAUT', 'Outcome', 'State', 'solve_many', 'solve_many_each',
           'solve_one']


class State(NamedTuple):
    """Solver state of one arm (or, batched, of B arms with a leading axis), updated in place.

    Attributes:
        b: (N, 3) chords, mm.
        psi: (N, 3) FK circle angles, rad (warm start of the next FK).
        T: (3,) tendon tensions, model units per mm.
        mode: (3,) int64 tendon modes (TAUT, STALL, SLACK).
        lin: (N, K_LEN) the joint terms (FK, energy, gradient) at ``b`` with the key they
            belong to (:mod:`~origami_ros.model.layout`, ``K_*``; all zero: none): a solve
            starting here takes them instead of evaluating them again.
    """

    b: np.ndarray
    psi: np.ndarray
    T: np.ndarray
    mode: np.ndarray
    lin: np.ndarray


class Outcome(NamedTuple):
    """Per-arm results of :func:`solve_many` (filled in place).

    Attributes:
        converged: (B,) bool.
        iterations: (B,) int64 Newton iterations over all increments.
        energy: (B,) potential energy, model units.
        stats: (B, 3) int64 line-search trials, active-set passes and Hessian evaluations
            (diagnostics).
    """

    converged: np.ndarray
    iterations: np.ndarray
    energy: np.ndarray
    stats: np.ndarray


@njit(cache=True)
def solve_one(st: State, d_from: np.ndarray, d_to: np.ndarray, s: np.ndarray, arm: Arm,
              stats: np.ndarray) -> tuple[bool, int, float]:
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
        stats: (3,) int64 counters.

    Returns:
        ``(converged, total iterations, energy)``.
    """
    b, psi, T, mode, _ = st          # lin: the Newton solve checks its key
    wk = workspace(b.shape[0])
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
def solve_many(st: State, d_from: np.ndarray, d_to: np.ndarray, s: np.ndarray, arm: Arm,
               out: Outcome) -> None:
    """Batched :func:`solve_one` over the leading axis, in parallel.

    Args:
        st: batched :class:`State` (b (B, N, 3), psi (B, N, 3), T (B, 3), mode (B, 3),
            lin (B, N, K_LEN)), in place.
        d_from: (B, 3) displacements of the start states, mm.
        d_to: (B, 3) target displacements, mm.
        s: (B, N, 3) VSJ stiffness.
        arm: the arm's :class:`~origami_ros.model.layout.Arm`.
        out: :class:`Outcome` receiving the per-arm results.
    """
    b, psi, T, mode, lin = st
    conv = out.converged
    iters = out.iterations
    energy = out.energy
    stats = out.stats
    for i in prange(b.shape[0]):
        c, it, e = solve_one(State(b[i], psi[i], T[i], mode[i], lin[i]), d_from[i], d_to[i],
                             s[i], arm, stats[i])
        conv[i] = c
        iters[i] = it
        energy[i] = e


@njit(cache=True, parallel=True)
def solve_many_each(st: State, d_from: np.ndarray, d_to: np.ndarray, s: np.ndarray, arm: Arm,
                    out: Outcome) -> None:
    """:func:`solve_many` with one parameter vector per arm: ``arm.prm`` is (B, N_PARAMS).

    Used where arms differ in a physical parameter (the force limit or ``kappa`` of domain
    randomisation); geometry entries must be the same for all arms (``tabs`` is shared).
    """
    b, psi, T, mode, lin = st
    tabs, chir, prm = arm
    conv = out.converged
    iters = out.iterations
    energy = out.energy
    stats = out.stats
    for i in prange(b.shape[0]):
        c, it, e = solve_one(State(b[i], psi[i], T[i], mode[i], lin[i]), d_from[i], d_to[i], s[i],
                             Arm(tabs, chir, prm[i]), stats[i])
        conv[i] = c
        iters[i] = it
        energy[i] = e
