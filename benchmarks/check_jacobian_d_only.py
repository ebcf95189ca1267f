#!/usr/bin/env python3
"""Whether the planner's D-only tip Jacobian could be computed with only the D columns (issue 25).

    NUMBA_NUM_THREADS=1 python benchmarks/check_jacobian_d_only.py [--arms 400]
        [--out out/check_jacobian_d_only.json]

``GoalSearch.refine`` with ``free_s`` False (the design search's polish) and the scenario
scoring's Gauss-Newton steps use only the D columns of ``sensitivity.tip_jacobian`` (the S
columns are multiplied by 0 or sliced off). This solves the same implicit system as
``_kkt_sensitivity`` with only the three D right-hand sides, on ``--arms`` random solved
arms, and reports how many Jacobians come out bit for bit the same, the largest relative
difference and the CPU ms a Jacobian both ways (seventh pass: not adopted, see
docs/performance.md).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from origami_ros.model import Equilibrium, ForwardModel
from origami_ros.model import sensitivity as sm

from _report import write_report


def tip_jacobian_d(model: ForwardModel, eq: Equilibrium) -> np.ndarray:
    """D tip / d D (3, 3): ``_kkt_sensitivity``'s system with the D right-hand sides only."""
    p, n = model.params, model.n
    b = np.ascontiguousarray(np.asarray(eq.chords, dtype=np.float64))
    s = np.ascontiguousarray(np.asarray(eq.stiffness, dtype=np.float64).reshape(n, 3))
    H = np.zeros((n, 3, 3))
    if not sm.arm_hessian(b, np.ascontiguousarray(eq.psi, dtype=np.float64), s, model.arm, H):
        raise ValueError('forward kinematics failed at this equilibrium')
    tol = 1e-9 * p.b_ini
    free = ((b > p.b_min + tol) & (b < p.b_ini - tol)).reshape(-1)
    Hf = np.zeros((3 * n, 3 * n))
    for j in range(n):
        Hf[3 * j:3 * j + 3, 3 * j:3 * j + 3] = H[j]
    fi = np.where(free)[0]
    mode = np.asarray(eq.mode)
    taut = [k for k in range(3) if mode[k] == sm.TAUT and np.any(free[k::3])]
    nf, nt = len(fi), len(taut)
    M = np.zeros((nf + nt, nf + nt))
    M[:nf, :nf] = Hf[np.ix_(fi, fi)]
    for r, k in enumerate(taut):
        col = (fi % 3 == k).astype(float)
        M[:nf, nf + r] = col
        M[nf + r, :nf] = col
    rhs = np.zeros((nf + nt, 3))
    for r, k in enumerate(taut):
        rhs[nf + r, k] = -1.0
    sol = np.linalg.lstsq(M, rhs, rcond=None)[0] if nf + nt else np.zeros((0, 3))
    db = np.zeros((3 * n, 3))
    db[fi] = sol[:nf]
    return sm.tip_chord_jacobian(model, eq) @ db


def main(argv: list[str] | None = None) -> int:
    """Run the check (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--arms', type=int, default=400)
    ap.add_argument('--out', default='out/check_jacobian_d_only.json')
    a = ap.parse_args(argv)
    m = ForwardModel(5)
    rng = np.random.default_rng(1)
    S = rng.uniform(0.4, 2.5, (a.arms, 15))
    D = rng.uniform(0.0, 60.0, (a.arms, 3))
    sol = m.solve_batch(D, S)
    eqs = [sol[i] for i in range(a.arms) if sol.converged[i]]
    same, rel = 0, 0.0
    for e in eqs:
        full, d_only = sm.tip_jacobian(m, e)[:, -3:], tip_jacobian_d(m, e)
        same += bool(np.array_equal(full, d_only))
        rel = max(rel, float(np.abs(full - d_only).max() / max(1e-30, np.abs(full).max())))
    t0 = time.process_time()
    for e in eqs:
        sm.tip_jacobian(m, e)
    t1 = time.process_time()
    for e in eqs:
        tip_jacobian_d(m, e)
    t2 = time.process_time()
    res = {'command': ' '.join(['python', 'benchmarks/check_jacobian_d_only.py',
                                *(argv if argv is not None else sys.argv[1:])]),
           'load_avg': os.getloadavg(), 'equilibria': len(eqs), 'bit_identical': same,
           'max_relative_difference': rel,
           'cpu_ms_per_jacobian': {'full': round((t1 - t0) / len(eqs) * 1e3, 4),
                                   'd_only': round((t2 - t1) / len(eqs) * 1e3, 4)}}
    print(res)
    write_report(res, a.out)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
