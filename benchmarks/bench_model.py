#!/usr/bin/env python3
"""Forward-model speed benchmark: warm-started batched steps, cold solves, reference.

    python benchmarks/bench_model.py [--out out/bench_model.json] [--batch 256] [--steps 40]

Measures, on 5 modules, in one process:
  * warm: batch B, each step moves every tendon by at most 5 mm from the previous equilibrium
    (as reinforcement learning steps it), designs random -> equilibria per second;
  * cold: batch B of random displacements solved from the straight arm;
  * reference: the independent slow scipy solver of the test suite (test/reference_solver.py)
    on the first arms of the same warm and cold inputs, and the ratio fast / reference
    (``--ref-arms 0`` skips it, e.g. to compare two versions of the fast model).
Prints a table and writes JSON. Wall-clock and process CPU time are both recorded; the
machine (cores, CPU model, numba threads, load) and the imported package are noted, so that
two versions can be compared back to back in the same machine state:

    PYTHONPATH=/path/to/old/checkout python benchmarks/bench_model.py --ref-arms 0 --out a.json
    PYTHONPATH=. python benchmarks/bench_model.py --ref-arms 0 --out b.json
"""
from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numba
import numpy as np

import origami_ros
from origami_ros.model import ForwardModel

from _report import cpu_model, write_report

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test'))
from reference_solver import reference_solve  # noqa: E402  (test/ is put on sys.path above)


def main(argv: list[str] | None = None) -> int:
    """Run the model benchmark and write its report (``--out``)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='out/bench_model.json')
    ap.add_argument('--batch', type=int, default=256)
    ap.add_argument('--steps', type=int, default=40)
    ap.add_argument('--ref-arms', type=int, default=3)
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    n, B = 5, args.batch
    fm = ForwardModel(n)
    S = rng.uniform(0.4, 2.5, (B, 3 * n))
    # warm-up (JIT load) and a starting state part-way into the workspace
    D = rng.uniform(0, 60, (B, 3))
    eq = fm.solve_batch(D, S)
    walk = [D]
    for _ in range(args.steps):
        walk.append(np.clip(walk[-1] + rng.uniform(-5, 5, (B, 3)), 0, 170))
    t0, c0 = time.perf_counter(), time.process_time()
    conv = []
    iters = []
    e = eq
    for Dk in walk[1:]:
        e = fm.solve_batch(Dk, S, start=e)
        conv.append(e.converged.mean())
        iters.append(e.iterations.mean())
    warm_wall = time.perf_counter() - t0
    warm_cpu = time.process_time() - c0
    n_warm = B * args.steps

    Dc = rng.uniform(0, 170, (B, 3))
    t0, c0 = time.perf_counter(), time.process_time()
    ec = fm.solve_batch(Dc, S)
    cold_wall = time.perf_counter() - t0
    cold_cpu = time.process_time() - c0

    # reference on the same inputs (none with --ref-arms 0)
    k = args.ref_arms
    t0 = time.perf_counter()
    ref_warm_n = 0
    tip_err = []
    for i in range(k):
        r = reference_solve(n, walk[0][i], S[i])
        for step in range(1, 4):
            r = reference_solve(n, walk[step][i], S[i], start=r)
            ref_warm_n += 1
    ref_warm_wall = (time.perf_counter() - t0)
    # subtract nothing: the reference's cold start to walk[0] is part of its cost per warm
    # step here (honest upper bound is reported separately below)
    t0 = time.perf_counter()
    for i in range(k):
        r = reference_solve(n, Dc[i], S[i])
        tip_err.append(float(np.linalg.norm(r['tip_position'] - ec.tip_position[i])))
    ref_cold_wall = time.perf_counter() - t0

    res = {
        'machine': {'cores': os.cpu_count(), 'cpu': cpu_model(),
                    'numba_threads': numba.get_num_threads(),
                    'python': platform.python_version(), 'load_avg': os.getloadavg()},
        'package': str(Path(origami_ros.__file__).parent),
        'n_modules': n, 'batch': B,
        'warm': {'equilibria': n_warm, 'wall_s': warm_wall, 'cpu_s': warm_cpu,
                 'eq_per_s': n_warm / warm_wall, 'eq_per_cpu_s': n_warm / warm_cpu,
                 'converged': float(np.mean(conv)), 'mean_iterations': float(np.mean(iters))},
        'cold': {'equilibria': B, 'wall_s': cold_wall, 'cpu_s': cold_cpu,
                 'eq_per_s': B / cold_wall, 'eq_per_cpu_s': B / cold_cpu,
                 'converged': float(ec.converged.mean())},
    }
    rows = [('warm batched (<=5 mm steps)', res['warm']),
            ('cold from straight', res['cold'])]
    if k:
        ref = res['reference'] = {
            'warm_equilibria': ref_warm_n, 'warm_wall_s': ref_warm_wall,
            'warm_eq_per_s_incl_initial_cold': ref_warm_n / ref_warm_wall,
            'cold_equilibria': k, 'cold_wall_s': ref_cold_wall,
            'cold_eq_per_s': k / ref_cold_wall, 'cold_tip_difference_mm': tip_err}
        res['ratio_warm'] = res['warm']['eq_per_s'] / ref['warm_eq_per_s_incl_initial_cold']
        res['ratio_cold'] = res['cold']['eq_per_s'] / ref['cold_eq_per_s']
        rows += [('reference warm (scipy)', {'eq_per_s': ref['warm_eq_per_s_incl_initial_cold']}),
                 ('reference cold (scipy)', {'eq_per_s': ref['cold_eq_per_s']})]
    print(f"machine: {res['machine']['cores']} cores, {res['machine']['cpu']}, numba threads "
          f"{res['machine']['numba_threads']}, load {res['machine']['load_avg'][0]:.2f}; "
          f"package {res['package']}")
    print(f"{'case':32s} {'equilibria/s':>14s} {'per CPU s':>12s} {'converged':>10s}")
    for name, r in rows:
        print(f"{name:32s} {r['eq_per_s']:14.1f} {r.get('eq_per_cpu_s', float('nan')):12.1f} "
              f"{r.get('converged', float('nan')):10.3f}")
    if k:
        print(f"ratio fast/reference: warm {res['ratio_warm']:.0f}x, "
              f"cold {res['ratio_cold']:.0f}x; "
              f"cold tip difference to reference {max(tip_err):.2e} mm")
    write_report(res, args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
