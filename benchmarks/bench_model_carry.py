#!/usr/bin/env python3
"""Warm steps with and without the start's carried joint terms, alternated in one process.

    NUMBA_NUM_THREADS=1 python benchmarks/bench_model_carry.py [--batch 128] [--steps 20] \
        [--reps 20] [--out out/bench_model_carry.json]

The same walk as ``bench_model_ab.py`` (5 modules, every tendon <= 5 mm per step from the last
equilibrium). "carried": each step starts from the last equilibrium as returned; "evaluated":
from the same equilibrium with its ``joint_terms`` zeroed, so the solve evaluates its start
point's FK, energy and gradient itself, as ``main`` did before they were carried (a warm step
of <= 5 mm is one continuation increment, so this is that solver's path). Both give the same
numbers bit for bit (checked here); the ratio of their CPU times is the speed-up per core.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from dataclasses import replace

import numba
import numpy as np

from origami_ros.model import ForwardModel

from _report import cpu_model, write_report


def walk_once(fm: ForwardModel, S: np.ndarray, walk: list[np.ndarray],
              carried: bool) -> tuple[float, np.ndarray]:
    """(CPU s of the warm steps, final chords) of one pass over the walk."""
    e = fm.solve_batch(walk[0], S)
    cpu = 0.0
    for D in walk[1:]:
        st = e if carried else replace(e, joint_terms=np.zeros_like(e.joint_terms))
        c0 = time.process_time()
        e = fm.solve_batch(D, S, start=st)
        cpu += time.process_time() - c0
        assert e.converged.all()
    return cpu, e.chords


def main(argv: list[str] | None = None) -> int:
    """Run the alternating benchmark; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='out/bench_model_carry.json')
    ap.add_argument('--batch', type=int, default=128)
    ap.add_argument('--steps', type=int, default=20)
    ap.add_argument('--reps', type=int, default=20)
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args(argv)
    n, B = 5, args.batch
    fm = ForwardModel(n)
    rng = np.random.default_rng(args.seed)
    S = rng.uniform(0.4, 2.5, (B, 3 * n))
    walk = [rng.uniform(0, 60, (B, 3))]
    for _ in range(args.steps):
        walk.append(np.clip(walk[-1] + rng.uniform(-5, 5, (B, 3)), 0, 170))
    load0 = os.getloadavg()
    walk_once(fm, S, walk[:3], True)                 # JIT load outside the timings
    t = {'carried': [], 'evaluated': []}
    ends = {}
    for rep in range(args.reps):
        order = ('evaluated', 'carried') if rep % 2 == 0 else ('carried', 'evaluated')
        for name in order:
            cpu, ends[name] = walk_once(fm, S, walk, name == 'carried')
            t[name].append(cpu)
        print(f"rep {rep + 1:2d}: carried / evaluated speed "
              f"{t['evaluated'][-1] / t['carried'][-1]:.3f}", flush=True)
    same = bool(np.array_equal(ends['carried'], ends['evaluated']))
    ratios = [a / b for a, b in zip(t['evaluated'], t['carried'])]
    n_eq = B * args.steps
    res = {'machine': {'cores': os.cpu_count(), 'cpu': cpu_model(),
                       'numba_threads': numba.get_num_threads(), 'nice': os.nice(0),
                       'load_avg_before': load0, 'load_avg_after': os.getloadavg()},
           'command': ' '.join(['benchmarks/bench_model_carry.py'] + sys.argv[1:]
                               if argv is None else argv),
           'batch': B, 'warm_steps': args.steps, 'reps': args.reps, 'order': 'ABBA',
           'bit_identical': same, 'times_s': t,
           'eq_per_cpu_s': {k: n_eq / statistics.median(v) for k, v in t.items()},
           'speed_carried_over_evaluated': statistics.median(t['evaluated'])
           / statistics.median(t['carried']),
           'per_rep_ratio_quartiles': [float(x) for x in np.percentile(ratios, [25, 50, 75])]}
    m = res['machine']
    eqs = res['eq_per_cpu_s']
    print(f"load {m['load_avg_before'][0]:.2f} -> {m['load_avg_after'][0]:.2f}; warm eq per "
          f"CPU s: carried {eqs['carried']:.0f}, evaluated {eqs['evaluated']:.0f}; speed "
          f"{res['speed_carried_over_evaluated']:.3f} (per-rep quartiles "
          f"{res['per_rep_ratio_quartiles']}); bit-identical: {same}")
    write_report(res, args.out)
    return 0 if same else 1


if __name__ == '__main__':
    sys.exit(main())
