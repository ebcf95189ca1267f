#!/usr/bin/env python3
"""Where one ``origami-train`` run's CPU goes, by part, without a profiler's distortion.

    NUMBA_NUM_THREADS=1 nice -n 10 python benchmarks/profile_training.py \
        [--steps 131072] [--out out/profile_training.json]

Runs ``bench_training.py``'s training side (``origami-train``'s set-up on ``one_obstacle``,
co-optimisation on) with process CPU time summed per call of a few functions: SB3's rollouts
and updates, ``VecNormalize.step_wait`` (the env step with SB3's normalisation), the env's
``step_wait``, the model kernels (``solve_many``, ``poses_many``), the collision check, the
policy's forward pass and value calls, the evaluations and their policy calls, the curve plot,
the set-up and the first reset (numba's first kernel load), the co-optimisation callback and
SB3's per-step callback dispatch. Nested parts are included in their callers (the kernels in the
env step, the env step in ``VecNormalize.step_wait``, the in-loop evaluations in the
rollouts). cProfile inflates small Python calls 3-10x here, so it was used only to find them;
each wrapper costs ~1 us per call. Prints a table and writes JSON.
"""
from __future__ import annotations

import argparse
import collections
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from _report import write_report


def main(argv: list[str] | None = None) -> int:
    """Run the profile (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--steps', type=int, default=131072)
    ap.add_argument('--out', default='out/profile_training.json')
    args = ap.parse_args(argv)
    import stable_baselines3.common.policies as pol  # noqa: PLC0415
    import torch  # noqa: PLC0415
    from stable_baselines3 import PPO  # noqa: PLC0415
    from stable_baselines3.common.callbacks import CallbackList  # noqa: PLC0415
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm  # noqa: PLC0415
    from stable_baselines3.common.vec_env import VecNormalize  # noqa: PLC0415

    import origami_ros.cli.train_run as tr  # noqa: PLC0415
    import origami_ros.coopt.callbacks as cb  # noqa: PLC0415
    import origami_ros.envs.core as core  # noqa: PLC0415
    import origami_ros.envs.vec_env as vec_env  # noqa: PLC0415
    import origami_ros.model.warm_batch as wb  # noqa: PLC0415
    from origami_ros.cli.train import main as train  # noqa: PLC0415
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])     # as bench_training.py
    cpu: dict[str, float] = collections.defaultdict(float)
    calls: dict[str, int] = collections.defaultdict(int)

    def wrap(owner: Any, name: str, key: str) -> None:
        f = getattr(owner, name)

        def g(*a: Any, **kw: Any) -> Any:
            c = time.process_time()
            try:
                return f(*a, **kw)
            finally:
                cpu[key] += time.process_time() - c
                calls[key] += 1
        setattr(owner, name, g)

    for owner, name, key in (
            (OnPolicyAlgorithm, 'collect_rollouts', 'rollouts'), (PPO, 'train', 'updates'),
            (VecNormalize, 'step_wait', 'VecNormalize.step_wait (env step included)'),
            (vec_env.OrigamiReachVecEnv, 'step_wait', 'env step_wait'),
            (wb, 'solve_many', 'kernel solve_many'), (wb, 'poses_many', 'kernel poses_many'),
            (core, 'arm_collisions', 'arm_collisions (kernels and wrapper)'),
            (pol.ActorCriticPolicy, 'forward', 'policy forward (rollouts)'),
            (pol.ActorCriticPolicy, 'predict_values', 'policy predict_values'),
            (tr.TrainingRun, 'evaluate_now', 'evaluations (periodic and final)'),
            (tr.TrainingRun, 'act', 'evaluations: policy calls (TrainingRun.act)'),
            (tr.TrainingRun, '__init__', 'set-up (TrainingRun: env, PPO, distribution)'),
            (OnPolicyAlgorithm, '_setup_learn', 'learn set-up (first reset: numba first load)'),
            (tr, 'plot_curve', 'curve plot'),
            (cb.CoOptCallback, '_on_rollout_start', 'co-optimisation rollout start'),
            (cb.CoOptCallback, '_on_rollout_end', 'co-optimisation rollout end'),
            (CallbackList, 'on_step', 'callbacks on_step')):
        wrap(owner, name, key)
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as d:
        c0 = time.process_time()
        rc = train(['--task', 'one_obstacle', '--design', 'coopt', '--timesteps', str(args.steps),
                    '--out', str(Path(d) / 'ck'), '--n-envs', '64', '--n-steps', '128',
                    '--checkpoint-every', str(10 ** 9), '--no-progress'])
        total = time.process_time() - c0
    if rc:
        return rc
    parts = {k: round(v, 3) for k, v in sorted(cpu.items(), key=lambda t: -t[1])}
    res = {'steps': args.steps, 'total_cpu_s': round(total, 3), 'cpu_s': parts,
           'calls': dict(calls), 'numba_threads': os.environ.get('NUMBA_NUM_THREADS'),
           'load_avg_before': load0, 'load_avg': os.getloadavg()}
    print(f'{args.steps} steps, {total:.2f} CPU s in all; per part (nested parts in callers):')
    for k, v in parts.items():
        print(f'  {k:45s} {v:8.3f} CPU s  {calls[k]:6d} calls')
    print(f'load {load0[0]:.2f} -> {res["load_avg"][0]:.2f}')
    write_report(res, args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
