#!/usr/bin/env python3
"""A/B speed of the forward model: this checkout against another one, in one process.

    git -C . archive <old-commit> origami_ros config | tar -x -C /tmp/old
    python benchmarks/bench_model_ab.py --old /tmp/old [--reps 15] [--out out/bench_model_ab.json]

Loads the other checkout's ``origami_ros`` under another package name beside this one and
times both ``ForwardModel``s on the same inputs (5 modules, batch B, random designs): a warm
walk (every tendon moves <= 5 mm per step from the previous equilibrium) and cold solves from
the straight arm. The two versions alternate, rep by rep (which one goes first alternates too),
so a shared, loaded machine slows both alike; process CPU time and wall time are both recorded
and the ratio new / old is reported per rep and as the ratio of medians. The tips of the two
versions are compared as well (they must agree). Use one numba thread
(``NUMBA_NUM_THREADS=1``) for the steadiest numbers.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import statistics
import sys
import time
from pathlib import Path

import numba
import numpy as np

import origami_ros
from origami_ros.model import ForwardModel

from _report import cpu_model, write_report


def load_other(root: Path, name: str = 'origami_ros_old'):
    """The ``origami_ros.model`` package of the checkout at ``root``, imported as ``name``."""
    pkg = root / 'origami_ros'
    spec = importlib.util.spec_from_file_location(name, pkg / '__init__.py',
                                                  submodule_search_locations=[str(pkg)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return importlib.import_module(f'{name}.model')


def run_case(fm, S, walk, Dc) -> tuple[float, float, float, float, np.ndarray]:
    """(warm cpu s, warm wall s, cold cpu s, cold wall s, tips) of one pass."""
    t0, c0 = time.perf_counter(), time.process_time()
    e = fm.solve_batch(walk[0], S)
    for D in walk[1:]:
        e = fm.solve_batch(D, S, start=e)
    warm = (time.process_time() - c0, time.perf_counter() - t0)
    t0, c0 = time.perf_counter(), time.process_time()
    ec = fm.solve_batch(Dc, S)
    cold = (time.process_time() - c0, time.perf_counter() - t0)
    assert e.converged.all() and ec.converged.all()
    return warm[0], warm[1], cold[0], cold[1], np.concatenate([e.tip_position, ec.tip_position])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--old', required=True, type=Path,
                    help='root of the other checkout (holds origami_ros/ and config/)')
    ap.add_argument('--out', default='out/bench_model_ab.json')
    ap.add_argument('--batch', type=int, default=128)
    ap.add_argument('--steps', type=int, default=20)
    ap.add_argument('--reps', type=int, default=15)
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args(argv)

    old = load_other(args.old.resolve())
    n, B = 5, args.batch
    models = {'old': old.ForwardModel(n), 'new': ForwardModel(n)}
    rng = np.random.default_rng(args.seed)
    S = rng.uniform(0.4, 2.5, (B, 3 * n))
    walk = [rng.uniform(0, 60, (B, 3))]
    for _ in range(args.steps):
        walk.append(np.clip(walk[-1] + rng.uniform(-5, 5, (B, 3)), 0, 170))
    Dc = rng.uniform(0, 170, (B, 3))
    tips = {}
    for name, fm in models.items():           # JIT load / compile, outside the timings
        tips[name] = run_case(fm, S, walk[:2], Dc)[4]
    t = {name: {'warm_cpu': [], 'warm_wall': [], 'cold_cpu': [], 'cold_wall': []}
         for name in models}
    for rep in range(args.reps):
        order = ('old', 'new') if rep % 2 == 0 else ('new', 'old')
        for name in order:
            wc, ww, cc, cw, tips[name] = run_case(models[name], S, walk, Dc)
            for key, v in zip(('warm_cpu', 'warm_wall', 'cold_cpu', 'cold_wall'),
                              (wc, ww, cc, cw)):
                t[name][key].append(v)
        speed = {c: t['old'][f'{c}_cpu'][-1] / t['new'][f'{c}_cpu'][-1] for c in ('warm', 'cold')}
        print(f"rep {rep + 1:2d}: speed new/old (CPU time) warm {speed['warm']:.3f}, "
              f"cold {speed['cold']:.3f}", flush=True)
    n_warm, n_cold = B * args.steps, B
    res = {'machine': {'cores': os.cpu_count(), 'cpu': cpu_model(),
                       'numba_threads': numba.get_num_threads(), 'load_avg': os.getloadavg()},
           'new': str(Path(origami_ros.__file__).parent), 'old': str(args.old.resolve()),
           'batch': B, 'warm_steps': args.steps, 'reps': args.reps,
           'max_tip_difference_mm': float(np.abs(tips['new'] - tips['old']).max()),
           'times_s': t}
    for case, count in (('warm', n_warm), ('cold', n_cold)):
        for clock in ('cpu', 'wall'):
            key = f'{case}_{clock}'
            med = {name: statistics.median(t[name][key]) for name in models}
            res[f'{key}_eq_per_s'] = {name: count / med[name] for name in models}
            res[f'{key}_speed_new_over_old'] = med['old'] / med['new']
            res[f'{key}_speed_per_rep'] = [a / b for a, b in zip(t['old'][key], t['new'][key])]
    print(f"machine: {res['machine']['cores']} cores, {res['machine']['cpu']}, numba threads "
          f"{res['machine']['numba_threads']}, load {res['machine']['load_avg'][0]:.2f}")
    print(f"{'case':12s} {'old eq/s':>10s} {'new eq/s':>10s} {'new/old':>8s}")
    for key in ('warm_cpu', 'warm_wall', 'cold_cpu', 'cold_wall'):
        r = res[f'{key}_eq_per_s']
        ratio = res[f'{key}_speed_new_over_old']
        print(f"{key:12s} {r['old']:10.0f} {r['new']:10.0f} {ratio:8.3f}")
    print(f"largest tip difference new vs old: {res['max_tip_difference_mm']:.2e} mm")
    write_report(res, args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
