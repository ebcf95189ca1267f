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
from .kinematics import arm_poses
from .layout import FASTMATH, P_SUB, Arm
from .newton import Work, newton_equilibrium, workspace

__all__ = ['SLACK', 'STALL', 'TAUT', 'Outcome', 'Saved', 'State', 'saved', 'chunks',
           'follow_many', 'solve_many', 'solve_one']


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
        frm: (N, F_LEN) the circle points and top frame at ``b``, ``psi`` with their key
            (:mod:`~origami_ros.model.layout`, ``F_*``; all zero: none): the first Hessian of
            a solve starting here takes them instead of computing them again.
    """

    b: np.ndarray
    psi: np.ndarray
    T: np.ndarray
    mode: np.ndarray
    lin: np.ndarray
    frm: np.ndarray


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


class Saved(NamedTuple):
    """Continuation scratch of :func:`solve_one`: the last converged state and the increment.

    Attributes:
        b: (N, 3) chords; psi: (N, 3) FK angles; T: (3,) tensions; mode: (3,) int64 modes;
        d: (3,) the increment's target displacements.
    """

    b: np.ndarray
    psi: np.ndarray
    T: np.ndarray
    mode: np.ndarray
    d: np.ndarray


@njit(cache=True, fastmath=FASTMATH)
def saved(N: int) -> Saved:
    """The :class:`Saved` scratch of :func:`solve_one` for an N-module arm."""
    return Saved(np.empty((N, 3)), np.empty((N, 3)), np.empty(3), np.empty(3, dtype=np.int64),
                 np.empty(3))


@njit(cache=True, fastmath=FASTMATH, inline='always')
def copy_state(b: np.ndarray, psi: np.ndarray, T: np.ndarray, mode: np.ndarray, b2: np.ndarray,
               psi2: np.ndarray, T2: np.ndarray, mode2: np.ndarray) -> None:
    """Copy chords, FK angles, tensions and modes into ``b2``, ``psi2``, ``T2``, ``mode2``."""
    for j in range(b.shape[0]):
        for k in range(3):
            b2[j, k] = b[j, k]
            psi2[j, k] = psi[j, k]
    for k in range(3):
        T2[k] = T[k]
        mode2[k] = mode[k]


# allocates nothing: see the note above active_set.Model
@njit(cache=True, fastmath=FASTMATH, _nrt=False)
def solve_one(st: State, d_from: np.ndarray, d_to: np.ndarray, s: np.ndarray, arm: Arm,
              stats: np.ndarray, wk: Work, sv: Saved) -> tuple[bool, int, float]:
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
        wk: :class:`~origami_ros.model.newton.Work` of an N-module arm
            (:func:`~origami_ros.model.newton.workspace`); scratch whose contents on entry do
            not matter, so one serves a whole chunk of a batch.
        sv: :class:`Saved` of an N-module arm (:func:`saved`), scratch as ``wk``.

    Returns:
        ``(converged, total iterations, energy)``.
    """
    b, psi, T, mode, _, _ = st       # lin, frm: the Newton solve checks their keys
    b_s, psi_s, T_s, mode_s, d = sv
    sub = arm.prm[P_SUB]
    span = 0.0
    for k in range(3):
        span = max(span, abs(d_to[k] - d_from[k]))
    n = max(1, int(math.ceil(span / sub - 1e-9)))
    dt_max = 1.0 / n
    dt_min = dt_max / 64.0
    total = 0
    energy = 0.0
    t = 0.0
    dt = dt_max
    while t < 1.0 - 1e-12:
        t_try = min(1.0, t + dt)
        for k in range(3):
            d[k] = d_from[k] + t_try * (d_to[k] - d_from[k])
        copy_state(b, psi, T, mode, b_s, psi_s, T_s, mode_s)
        ok, its, e = newton_equilibrium(st, s, d, arm, stats, wk)
        total += its
        if ok:
            t = t_try
            energy = e
            dt = min(dt * 2.0, dt_max)
        else:
            copy_state(b_s, psi_s, T_s, mode_s, b, psi, T, mode)
            dt *= 0.5
            if dt < dt_min:
                return False, total, energy
    return True, total, energy


CHUNKS_PER_THREAD = 4   # batch chunks per numba thread (see chunks)


def chunks(B: int, threads: int) -> int:
    """How many chunks the batch loops cut a batch of B into, on ``threads`` numba threads.

    Each chunk holds one workspace (:class:`~origami_ros.model.newton.Work` and
    :class:`Saved`, ~25 small arrays) for all its arms, instead of one per arm; a few chunks per
    thread keep the threads' shares even when arms differ in cost.
    """
    return min(B, CHUNKS_PER_THREAD * max(1, threads))   # 0 for an empty batch


# The batch loops bind their output arrays from ``out`` one attribute per statement, before the
# loop: bound by a tuple assignment (``conv, iters, ... = out`` or ``= out.a, out.b``), or
# written through ``out`` in an inlined helper, the prange loop's results never reached the
# caller's arrays (numba 0.68; test_model checks every result field of solve_batch).


@njit(cache=True, fastmath=FASTMATH, parallel=True)
def solve_many(st: State, d_from: np.ndarray, d_to: np.ndarray, s: np.ndarray, arm: Arm,
               out: Outcome, nch: int) -> None:
    """Batched :func:`solve_one` over the leading axis, in parallel.

    Args:
        st: batched :class:`State` (b (B, N, 3), psi (B, N, 3), T (B, 3), mode (B, 3),
            lin (B, N, K_LEN), frm (B, N, F_LEN)), in place.
        d_from: (B, 3) displacements of the start states, mm.
        d_to: (B, 3) target displacements, mm.
        s: (B, N, 3) VSJ stiffness.
        arm: the arm's :class:`~origami_ros.model.layout.Arm` with ``prm`` of shape
            (1, N_PARAMS), one parameter vector for all arms, or (B, N_PARAMS), one per arm
            (where arms differ in a physical parameter: the force limit or ``kappa`` of domain
            randomisation; geometry entries must be the same for all, ``tabs`` is shared).
        out: :class:`Outcome` receiving the per-arm results.
        nch: number of chunks (:func:`chunks`); each runs its arms in order on one workspace.
    """
    b, psi, T, mode, lin, frm = st
    tabs, chir, prm = arm
    conv = out.converged
    iters = out.iterations
    energy = out.energy
    stats = out.stats
    B = b.shape[0]
    N = b.shape[1]
    each = prm.shape[0] > 1
    for c in prange(nch):
        wk = workspace(N)
        sv = saved(N)
        for i in range(c * B // nch, (c + 1) * B // nch):
            ok, it, e = solve_one(State(b[i], psi[i], T[i], mode[i], lin[i], frm[i]), d_from[i],
                                  d_to[i], s[i], Arm(tabs, chir, prm[i if each else 0]),
                                  stats[i], wk, sv)
            conv[i] = ok
            iters[i] = it
            energy[i] = e


@njit(cache=True, fastmath=FASTMATH, parallel=True)
def follow_many(st: State, d_now: np.ndarray, paths: np.ndarray, moving: np.ndarray,
                s: np.ndarray, arm: Arm, last: Outcome, conv: np.ndarray, pos: np.ndarray,
                plates: np.ndarray, nch: int) -> None:
    """Rows 1..K-1 of B tendon paths, each arm row after row from its state (in place).

    Per arm the solves of :func:`solve_many` called once per row (``solve_many(state,
    d_now, paths[:, i], ...)`` for i = 1..K-1, each row from the previous one's state), so the
    same numbers; rows where ``moving[b, i]`` is false are not solved.

    Args:
        st: batched :class:`State` at row 0 (or the last row solved), in place.
        d_now: (B, 3) the displacements of the states, mm; left at each arm's last row solved.
        paths: (B, K, 3) tendon displacements, mm.
        moving: (B, K) bool, which arm's rows are solved.
        s: (B, N, 3) VSJ stiffness.
        arm: the arm's :class:`~origami_ros.model.layout.Arm`, ``prm`` one row (1, N_PARAMS).
        last: :class:`Outcome` (B,) of each arm's last solve (kept where none is solved;
            ``stats`` is scratch).
        conv: (B,) bool, and-ed with every solve's convergence.
        pos: (B, K) int64, where in ``plates`` the plate poses after row i of arm b go
            (:func:`~origami_ros.model.kinematics.arm_poses`); ignored when ``plates`` is empty.
        plates: (R, N+1, 4, 4), or (0, N+1, 4, 4) for none.
        nch: number of chunks (:func:`chunks`); each runs its arms in order on one workspace.
    """
    b, psi, T, mode, lin, frm = st
    tabs, chir, prm = arm
    l_conv = last.converged
    l_iters = last.iterations
    l_energy = last.energy
    stats = last.stats
    B = b.shape[0]
    K = paths.shape[1]
    N = b.shape[1]
    want = plates.shape[0] > 0
    for c in prange(nch):
        wk = workspace(N)
        sv = saved(N)
        tip = np.empty((4, 4))
        for a in range(c * B // nch, (c + 1) * B // nch):
            for i in range(1, K):
                if not moving[a, i]:
                    continue
                ok, it, e = solve_one(State(b[a], psi[a], T[a], mode[a], lin[a], frm[a]),
                                      d_now[a], paths[a, i], s[a], Arm(tabs, chir, prm[0]),
                                      stats[a], wk, sv)
                for k in range(3):
                    d_now[a, k] = paths[a, i, k]
                l_conv[a] = ok
                l_iters[a] = it
                l_energy[a] = e
                conv[a] = conv[a] and ok
                if want:
                    arm_poses(b[a], psi[a], tabs, chir, prm[0], plates[pos[a, i]], tip)
