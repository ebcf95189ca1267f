#!/usr/bin/env python3
"""Training throughput: environment steps per second inside PPO, co-optimisation on.

    python benchmarks/bench_training.py [--steps 65536] [--out out/bench_training.json]

Runs ``origami-train``'s exact set-up (config/training.yaml: 64 batched envs, n_steps 128,
batch 512, 10 epochs, VecNormalize, the co-optimisation callback) on ``one_obstacle`` for
``--steps`` steps and reports steps/s (rollout and PPO updates included) and the projected wall
time of the paper's 4 M-step budget. Prints a table and writes JSON.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from origami_ros.cli.train import main as train

from _report import write_report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--steps', type=int, default=65536)
    ap.add_argument('--out', default='out/bench_training.json')
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as d:
        t0, c0 = time.perf_counter(), time.process_time()
        rc = train(['--task', 'one_obstacle', '--design', 'coopt', '--timesteps', str(args.steps),
                    '--out', str(Path(d) / 'ck'), '--n-envs', '64', '--n-steps', '128',
                    '--checkpoint-every', str(10 ** 9), '--no-progress'])
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if rc:
        return rc
    res = {'steps': args.steps, 'wall_s': wall, 'cpu_s': cpu, 'steps_per_s': args.steps / wall,
           'projected_4M_hours': 4e6 / (args.steps / wall) / 3600, 'cores': os.cpu_count(),
           'load_avg': os.getloadavg(),
           'includes': 'process start-up, JIT cache load, final checkpoint'}
    print(f"{'steps':>10s} {'wall s':>8s} {'steps/s':>9s} {'4 M steps (h)':>14s}")
    print(f"{args.steps:10d} {wall:8.1f} {res['steps_per_s']:9.0f} "
          f"{res['projected_4M_hours']:14.2f}")
    print(f"machine: {res['cores']} cores, load {res['load_avg'][0]:.2f}")
    write_report(res, args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
