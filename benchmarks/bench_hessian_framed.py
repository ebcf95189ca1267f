#!/usr/bin/env python3
"""The Hessian from joint_eval's frame rows against the full one, interleaved (one build).

    NUMBA_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_hessian_framed.py [--reps 15]

On ``profile_model.py``'s warm walk's final equilibria (5 modules, batch 256), times in
alternation (ABBA) ``profile_model``'s compiled loops of joint_eval alone, joint_eval +
``joint_hessian`` and joint_eval + ``joint_hessian_framed`` (process CPU time), and prints each
Hessian's cost per module (loop minus joint_eval alone) and their per-rep ratio's median and
quartiles. One after the other, as ``profile_model.py`` times them, load drift moves the two.
"""
from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from profile_model import _time_eval, _time_framed

from origami_ros.model import ForwardModel


def main() -> None:
    """Time the two Hessians in alternation and print the result."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--reps', type=int, default=15)
    ap.add_argument('--inner', type=int, default=10)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n, B = 5, 256
    fm = ForwardModel(n)
    S = rng.uniform(0.4, 2.5, (B, 3 * n))
    D = rng.uniform(0, 60, (B, 3))
    eq = e = fm.solve_batch(D, S)
    for _ in range(40):
        D = np.clip(D + rng.uniform(-5, 5, (B, 3)), 0, 170)
        e = fm.solve_batch(D, S, start=e)
    db = np.ascontiguousarray((e.chords - eq.chords) / 3.0)
    b, psi, arm = np.ascontiguousarray(e.chords), np.ascontiguousarray(e.psi), fm.arm
    R, calls = args.inner, args.inner * B * n

    def cpu(fn: Callable[..., object], *a: Any) -> float:
        c0 = time.process_time()
        fn(*a)
        return (time.process_time() - c0) / calls

    full = lambda: cpu(_time_eval, b, psi, db, arm, R, True)      # noqa: E731
    framed = lambda: cpu(_time_framed, b, psi, db, arm, R)         # noqa: E731
    base = lambda: cpu(_time_eval, b, psi, db, arm, R, False)      # noqa: E731
    full(), framed(), base()
    load0 = os.getloadavg()[0]
    tf, tr, ratios = [], [], []
    for k in range(args.reps):
        order = (full, framed) if k % 2 == 0 else (framed, full)
        t0 = base()
        res = {fn: fn() - t0 for fn in order}
        tf.append(res[full])
        tr.append(res[framed])
        ratios.append(res[full] / res[framed])
    q = statistics.quantiles(ratios, n=4)
    print(f'load {load0:.2f} -> {os.getloadavg()[0]:.2f}; per module, median of {args.reps}: '
          f'joint_hessian {1e6 * statistics.median(tf):.3f} us, joint_hessian_framed '
          f'{1e6 * statistics.median(tr):.3f} us; full / framed per rep: median '
          f'{statistics.median(ratios):.3f}, quartiles {q[0]:.3f}-{q[2]:.3f}')


if __name__ == '__main__':
    main()
