#!/usr/bin/env python3
"""FK + energy + gradient and the exact Hessian of this tree and an old one, alternated.

    NUMBA_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_model_kernels_ab.py \
        [--old-ref 8d581b1] [--reps 8]

Both trees' ``joint_eval`` and ``joint_hessian`` are compiled into the same timing loop (one
thread, process CPU time) and run on the same equilibria (5 modules, batch 256), old and new
alternated; prints the per-module cost of each and checks that both give the same sum. Tells
whether a speed difference of the solves is in these kernels or around them.
"""
from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

import numpy as np
from bench_model_ab import OLD_NAME, extract_ref, load_other
from profile_model import eval_loop

import origami_ros.model.energy as new_energy
from origami_ros.model import ForwardModel


def main(argv: list[str] | None = None) -> int:
    """Run the kernel A/B; returns the exit status (1 when the trees' sums differ)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--old-ref', default='8d581b1')
    ap.add_argument('--cache-dir', type=Path, default=Path('/tmp/origami_ros_ab'))
    ap.add_argument('--reps', type=int, default=8)
    args = ap.parse_args(argv)
    root, _ = extract_ref(args.old_ref, args.cache_dir.resolve())
    load_other(root)
    old_energy = importlib.import_module(f'{OLD_NAME}.model.energy')
    fm = ForwardModel(5)
    rng = np.random.default_rng(0)
    B, R = 256, 10
    e = fm.solve_batch(rng.uniform(0, 80, (B, 3)), rng.uniform(0.4, 2.5, (B, 15)))
    b, psi = e.chords.copy(), e.psi.copy()
    db = np.zeros_like(b)
    loops = {'new': eval_loop(new_energy.joint_eval, new_energy.joint_hessian),
             'old': eval_loop(old_energy.joint_eval, old_energy.joint_hessian)}
    for f in loops.values():                       # compile outside the timings
        f(b, psi, db, fm.arm, 1, True)
        f(b, psi, db, fm.arm, 1, False)
    t = {n: {'eval': [], 'both': []} for n in loops}
    sums = {}
    for rep in range(args.reps):
        for n in (('old', 'new') if rep % 2 else ('new', 'old')):
            c0 = time.process_time()
            sums[n] = loops[n](b, psi, db, fm.arm, R, False)
            t[n]['eval'].append(time.process_time() - c0)
            c0 = time.process_time()
            loops[n](b, psi, db, fm.arm, R, True)
            t[n]['both'].append(time.process_time() - c0)
    calls = R * B * 5
    for n in loops:
        te = np.median(t[n]['eval']) / calls * 1e6
        th = np.median(t[n]['both']) / calls * 1e6 - te
        print(f'{n}: joint_eval {te:.3f} us, joint_hessian {th:.3f} us per module '
              f'(sum {sums[n]!r})')
    return 0 if sums['new'] == sums['old'] else 1


if __name__ == '__main__':
    sys.exit(main())
