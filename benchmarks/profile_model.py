#!/usr/bin/env python3
"""Where the forward model's warm-step time goes: per-kernel costs times call counts.

    NUMBA_NUM_THREADS=1 python benchmarks/profile_model.py [--batch 256] [--steps 40] \
        [--out out/profile_model.json]

numba inlines the kernels into one compiled function, so a sampling profiler sees one symbol.
This script measures instead, on one thread and in process CPU time, in one run:

  * the warm walk of ``bench_model.py`` (5 modules, batch B, every tendon <= 5 mm per step),
    its whole ``solve_batch`` time and the kernel calls it made (the solver's counters:
    line-search trials, active-set passes, Hessian evaluations; Newton iterations);
  * each kernel alone on the walk's final equilibria, in a compiled loop: the FK solve from a
    tangent prediction (as a line-search trial starts it), FK + energy + gradient
    (``joint_eval``), the exact Hessian (``joint_hessian``; also ``joint_hessian_framed``,
    which takes joint_eval's circle points and top frame, as the solver's Hessians after a
    line-search trial do; the shares count every Hessian at the full cost), one active-set
    pass, the
    ``solve_batch`` Python wrapper around the kernels (input checks, state copies, result poses);
  * the share of the walk's time of each = calls x cost per call / walk time; what is left is
    the Newton loop's own bookkeeping (steps, ratio tests, merit, copies, workspace).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from typing import Any

import numba
import numpy as np
from numba import njit

from origami_ros.model import ForwardModel
from origami_ros.model.energy import joint_eval, joint_hessian
from origami_ros.model.hessian import joint_hessian_framed
from origami_ros.model.kinematics import fk_solve
from origami_ros.model.layout import L_DP, L_LEN, W_ROWS, X_ROWS, Arm

from _report import cpu_model, write_report


@njit(cache=False)
def _time_fk(b: np.ndarray, psi: np.ndarray, db: np.ndarray, arm: Arm, reps: int):
    """FK solves from the tangent prediction psi + D db at chords b + db (all arms/modules)."""
    tabs, chir, prm = arm
    B, N = b.shape[0], b.shape[1]
    W = np.empty((W_ROWS, 3))
    lin = np.zeros((N, L_LEN))
    bt = np.empty((N, 3))
    ps = np.empty((N, 3))
    pr = np.empty((N, 3))
    pred = np.empty((B, N, 3))
    for i in range(B):        # the predictions, from the sensitivities at the equilibrium
        for j in range(N):
            for k in range(3):
                ps[j, k] = psi[i, j, k]
        for j in range(N):
            joint_eval(b[i], ps, psi[i], j, tabs, chir[j], prm, True, lin, W)
            for k in range(3):
                acc = psi[i, j, k]
                for q in range(3):
                    acc += lin[j, L_DP + 3 * k + q] * db[i, j, q]
                pred[i, j, k] = acc
    n_ok = 0
    for _ in range(reps):
        for i in range(B):
            for j in range(N):
                for k in range(3):
                    bt[j, k] = b[i, j, k] + db[i, j, k]
                    ps[j, k] = pred[i, j, k]
                    pr[j, k] = psi[i, j, k]
            for j in range(N):
                n_ok += fk_solve(bt, ps, pr, j, tabs, chir[j], prm, W)
    return n_ok


def eval_loop(joint_eval: object, joint_hessian: object) -> object:
    """A compiled timing loop of the given ``joint_eval`` (and ``joint_hessian``) kernels.

    ``loop(b, psi, db, arm, reps, hess)``: joint_eval (FK + energy + gradient) at chords
    ``b + db`` from ``psi``, for every arm and module, ``reps`` times; with ``hess`` also
    joint_hessian there. Returns a sum of the results (so nothing is optimised away).
    ``benchmarks/bench_model_kernels_ab.py`` builds it from another tree's kernels too.
    """
    @njit(cache=False)
    def loop(b: np.ndarray, psi: np.ndarray, db: np.ndarray, arm: Arm, reps: int,
             hess: bool) -> float:
        tabs, chir, prm = arm
        B, N = b.shape[0], b.shape[1]
        W = np.empty((X_ROWS, 3))
        lin = np.zeros((N, L_LEN))
        H = np.zeros((3, 3))
        bt = np.empty((N, 3))
        ps = np.empty((N, 3))
        pr = np.empty((N, 3))
        acc = 0.0
        for _ in range(reps):
            for i in range(B):
                for j in range(N):
                    for k in range(3):
                        bt[j, k] = b[i, j, k] + db[i, j, k]
                        ps[j, k] = psi[i, j, k]
                        pr[j, k] = psi[i, j, k]
                for j in range(N):
                    _, e = joint_eval(bt, ps, pr, j, tabs, chir[j], prm, True, lin, W)
                    acc += e + lin[j, 1]
                    if hess:
                        joint_hessian(bt, ps, j, tabs, chir[j], prm, lin, H, W)
                        acc += H[0, 0] + H[1, 2]
        return acc
    return loop


_time_eval = eval_loop(joint_eval, joint_hessian)


@njit(inline='always')
def _hessian_framed(bt: np.ndarray, ps: np.ndarray, j: int, tabs: Any, c: Any, prm: Any,
                    lin: np.ndarray, H: np.ndarray, W: np.ndarray) -> None:
    """``joint_hessian_framed`` in ``joint_hessian``'s signature (it needs no FK angles).

    It takes the circle points and top frame joint_eval left in its work array, as the
    solver's Hessians after a line-search trial do.
    """
    joint_hessian_framed(bt, j, tabs, c, prm, lin, H, W)


# :func:`eval_loop`'s loop (with ``hess``), the Hessian from joint_eval's frame rows
_time_framed = eval_loop(joint_eval, _hessian_framed)


def _cpu(fn: Callable[..., object], *a: Any) -> float:
    c0 = time.process_time()
    fn(*a)
    return time.process_time() - c0


def main(argv: list[str] | None = None) -> int:
    """Profile the model kernels and write the report (``--out``)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='out/profile_model.json')
    ap.add_argument('--batch', type=int, default=256)
    ap.add_argument('--steps', type=int, default=40)
    ap.add_argument('--reps', type=int, default=20)
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    n, B = 5, args.batch
    fm = ForwardModel(n)
    S = rng.uniform(0.4, 2.5, (B, 3 * n))
    D = rng.uniform(0, 60, (B, 3))
    eq = fm.solve_batch(D, S)
    walk = [D]
    for _ in range(args.steps):
        walk.append(np.clip(walk[-1] + rng.uniform(-5, 5, (B, 3)), 0, 170))
    # the walk: time and counters
    load0 = os.getloadavg()
    c0 = time.process_time()
    e = eq
    its = 0
    st = np.zeros(3, dtype=np.int64)
    for Dk in walk[1:]:
        e = fm.solve_batch(Dk, S, start=e)
        its += int(e.iterations.sum())
        st += fm.last_stats.sum(axis=0)
    walk_cpu = time.process_time() - c0
    n_solves = B * args.steps
    trials, passes, hessians = (int(x) for x in st)
    # chord moves of a typical Newton step: the walk's mean step per Newton iteration
    db = (e.chords - eq.chords) / max(1.0, its / B)
    db = np.ascontiguousarray(db)
    b = np.ascontiguousarray(e.chords)
    psi = np.ascontiguousarray(e.psi)
    arm = fm.arm
    # compile, then time each kernel
    _time_fk(b, psi, db, arm, 1)
    _time_eval(b, psi, db, arm, 1, False)
    _time_eval(b, psi, db, arm, 1, True)
    R = args.reps
    calls = R * B * n
    t_fk = _cpu(_time_fk, b, psi, db, arm, R) / calls
    t_eval = _cpu(_time_eval, b, psi, db, arm, R, False) / calls
    t_eh = _cpu(_time_eval, b, psi, db, arm, R, True) / calls
    t_hess = t_eh - t_eval
    _time_framed(b, psi, db, arm, 1, True)
    t_framed = _cpu(_time_framed, b, psi, db, arm, R, True) / calls - t_eval
    # the Python wrapper: solve_batch at the equilibrium it starts from (no Newton step)
    Dl = walk[-1]
    fm.solve_batch(Dl, S, start=e)
    c0 = time.process_time()
    for _ in range(R):
        fm.solve_batch(Dl, S, start=e)
    t_same = (time.process_time() - c0) / R    # one batch solved where it already is
    same_stats = fm.last_stats.sum(axis=0)
    # accounting of the walk, per equilibrium
    # every trial, per module; a warm step's start takes the FK, energy and gradient its start
    # equilibrium carries (Equilibrium.joint_terms), so it evaluates none (an increment retried
    # from a restored state would, counted in the rest)
    fk_calls = n * trials
    h_calls = n * hessians
    share = {
        'fk_solve (FK Newton, from the tangent prediction)': fk_calls * t_fk,
        'energy + gradient after the FK (joint_eval minus FK)': fk_calls * (t_eval - t_fk),
        'exact Hessian (joint_hessian)': h_calls * t_hess,
    }
    share['active set, Newton step, line search bookkeeping, wrapper (rest)'] = (
        walk_cpu - sum(share.values()))
    res = {
        'machine': {'cores': os.cpu_count(), 'cpu': cpu_model(),
                    'numba_threads': numba.get_num_threads(), 'load_avg_before': load0,
                    'load_avg_after': os.getloadavg()},
        'n_modules': n, 'batch': B, 'steps': args.steps,
        'walk': {'equilibria': n_solves, 'cpu_s': walk_cpu, 'eq_per_cpu_s': n_solves / walk_cpu,
                 'newton_iterations_per_eq': its / n_solves,
                 'line_search_trials_per_eq': trials / n_solves,
                 'active_set_passes_per_eq': passes / n_solves,
                 'hessians_per_eq': hessians / n_solves},
        'per_call_us': {'fk_solve': 1e6 * t_fk, 'joint_eval': 1e6 * t_eval,
                        'joint_hessian': 1e6 * t_hess,
                        'joint_hessian_framed': 1e6 * t_framed,
                        'solve_batch_at_its_start_per_arm': 1e6 * t_same / B},
        'at_start_stats_per_arm': (same_stats / B).tolist(),
        'share_of_walk': {k: v / walk_cpu for k, v in share.items()},
    }
    w = res['walk']
    print(f"warm walk: {w['eq_per_cpu_s']:.0f} eq per CPU s; per equilibrium "
          f"{w['newton_iterations_per_eq']:.2f} Newton its, {w['line_search_trials_per_eq']:.2f} "
          f"trials, {w['active_set_passes_per_eq']:.2f} active-set passes, "
          f"{w['hessians_per_eq']:.2f} Hessians ({1e6 * walk_cpu / n_solves:.1f} us)")
    for k, v in res['per_call_us'].items():
        print(f'  {k:40s} {v:8.3f} us')
    for k, v in res['share_of_walk'].items():
        print(f'  {100 * v:5.1f} %  {k}')
    write_report(res, args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
