#!/usr/bin/env python3
"""The training env's step, this checkout against the ``solve_batch`` step it replaced.

    NUMBA_NUM_THREADS=1 nice -n 10 python benchmarks/bench_env_step.py \
        [--reps 8] [--steps 128] [--out out/bench_env_step.json]

The VecEnv of ``origami-train`` (64 arms, ``one_obstacle``, config/training.yaml's
randomisation and safety margin, random designs and actions) is stepped in one process by
this checkout's ``OrigamiReachVecEnv`` (``new``) and by the reference kept in
``test/unit/test_warm_batch.py`` (``old``: the core's step on ``ForwardModel.solve_batch`` and
the VecEnv's earlier ``step_wait``), blocks of ``--steps`` steps in the order ABBA ABBA ...,
on the same actions. Process CPU time per 64-arm step; for ``new`` also the share of the
numba kernels (``solve_many`` and ``poses_many``) and the rest (the env's Python). The
two rollouts' observations are checked equal at the end (the unit test checks much more).
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / 'test' / 'unit'))
sys.path.insert(0, str(ROOT / 'test'))      # reference_vec_env, which test_warm_batch imports

import origami_ros.model.warm_batch as wb  # noqa: E402
from origami_ros.envs.randomisation import Randomisation  # noqa: E402
from origami_ros.envs.vec_env import OrigamiReachVecEnv  # noqa: E402
from origami_ros.locate import load_config  # noqa: E402

from _report import cpu_model, write_report  # noqa: E402

if TYPE_CHECKING:
    from collections.abc import Callable


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--reps', type=int, default=8)
    ap.add_argument('--steps', type=int, default=128)
    ap.add_argument('--out', default='out/bench_env_step.json')
    args = ap.parse_args(argv)
    from test_warm_batch import _OldVecEnv  # noqa: PLC0415 - the reference, kept in the test

    kernel = [0.0]

    def timed(f: Callable) -> Callable:
        def g(*a: Any) -> Any:
            c = time.process_time()
            try:
                return f(*a)
            finally:
                kernel[0] += time.process_time() - c
        return g

    for name in ('solve_many', 'poses_many'):
        setattr(wb, name, timed(getattr(wb, name)))
    cfg = load_config('training')
    rnd = Randomisation.from_config(cfg['randomisation'])
    safety = cfg['safety']
    envs = {}
    for name, cls in (('old', _OldVecEnv), ('new', OrigamiReachVecEnv)):
        v = cls(64, 'one_obstacle', 5, randomisation=rnd, seed=0,
                safety_margin_mm=float(safety['margin_mm']), safety_cost=float(safety['cost']))
        v.set_designs(np.random.default_rng(0).uniform(0.4, 2.5, (64, 15)))
        v.reset()
        envs[name] = v
    rng = np.random.default_rng(1)
    acts = rng.uniform(-1, 1, (2 * args.reps + 2, args.steps, 64, 3))
    cpu = {'old': [], 'new': []}
    rest = []
    last = {}
    load0 = os.getloadavg()
    for rep in range(args.reps + 1):       # rep 0: warm-up, not recorded
        for j, name in enumerate(('old', 'new', 'new', 'old')):
            v = envs[name]
            a = acts[2 * rep + (j >= 2)]     # both see the same blocks, in order
            kernel[0] = 0.0
            c0 = time.process_time()
            for k in range(args.steps):
                v.step_async(a[k])
                last[name] = v.step_wait()[0]
            dt = (time.process_time() - c0) / args.steps * 1e3
            if rep:
                cpu[name].append(dt)
                if name == 'new':
                    rest.append(dt - kernel[0] / args.steps * 1e3)
    same = bool(np.array_equal(last['old'], last['new']))
    med = {k: statistics.median(x) for k, x in cpu.items()}
    res = {'cpu_ms_per_step': {k: [round(t, 4) for t in x] for k, x in cpu.items()},
           'median_ms': med, 'new_over_old': med['new'] / med['old'],
           'new_rest_ms_median': statistics.median(rest),
           'new_kernel_ms_median': med['new'] - statistics.median(rest),
           'saved_cpu_s_per_65536_steps': (med['old'] - med['new']) * 1024 / 1e3,
           'observations_equal': same, 'reps': args.reps, 'steps_per_block': args.steps,
           'order': 'ABBA', 'cpu': cpu_model(), 'cores': os.cpu_count(),
           'numba_threads': os.environ.get('NUMBA_NUM_THREADS'),
           'load_avg_before': load0, 'load_avg': os.getloadavg()}
    print(f"CPU ms per 64-arm step, median of {args.reps}: old {med['old']:.3f}, "
          f"new {med['new']:.3f} (kernels {res['new_kernel_ms_median']:.3f}, rest "
          f"{res['new_rest_ms_median']:.3f}); new / old {res['new_over_old']:.3f}; "
          f"{res['saved_cpu_s_per_65536_steps']:.2f} CPU s fewer per 65,536 steps; "
          f"observations equal: {same}")
    print(f"load {load0[0]:.2f} -> {res['load_avg'][0]:.2f}")
    write_report(res, args.out)
    return 0 if same else 1


if __name__ == '__main__':
    sys.exit(main())
