#!/usr/bin/env python3
"""How long the 5-seed x 2-task sweep takes here: short sweeps measured, the full one projected.

    python benchmarks/bench_sweep_projection.py [--config config/sweep.yaml] [--method coopt_mb] \
        [--budgets 98304 196608] [--workers 2] [--out out/bench_sweep_projection.json]

The full sweep (issue 25's row: ``coopt_mb``, seeds 0-4, both tasks of ``config/sweep.yaml`` at
the paper's budgets, two one-CPU workers) takes 1-2 h on this machine, too long to run beside
other work. This benchmark runs the same trials, the same way, at short budgets and extrapolates:

1. For each budget ``b`` of ``--budgets`` it runs ``origami-sweep`` (local Ray, ``--workers``
   concurrent trials) on one trial per task (seed 0, the method's own settings, the default
   evaluation and checkpoint periods: everything a real trial does, at ``b`` steps). With two
   workers and two tasks both trials run at the same time, as the full sweep's trials do.
2. Each trial's wall time (``sweep_state.json``: process start-up, the method's model design
   search and demonstrations, training, evaluations, checkpoints) is fitted per task as
   ``a + c * b``: ``a`` the fixed part, ``c`` the seconds per env step with the other worker busy.
3. The full sweep is list-scheduled on ``--workers`` workers in the sweep's own queue order
   (``origami_ros.cli.sweep.expand``), each trial taking ``a + c * budget``, plus the sweep's
   own overhead measured here (Ray's start and the report: sweep wall time less its longest
   trial).

The projection assumes the per-step cost does not change with the budget (schedules only rescale;
the evaluation and checkpoint periods are counted once per period in ``c``). Budgets are rounded
to whole PPO rollouts (64 envs x 128 steps = 8,192). Prints the fit and the projection and writes
JSON (machine, load before and after each sweep).
"""
from __future__ import annotations

import argparse
import heapq
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from origami_ros.cli.sweep import expand, load_sweep
from origami_ros.cli.sweep import main as sweep_main

from _report import cpu_model, write_report

ROLLOUT = 64 * 128          # env steps per PPO rollout of origami-train (config/training.yaml)


def short_sweep(cfg: dict, method: str, budget: int, workers: int, root: Path) -> dict:
    """One sweep of one seed-0 trial per task at ``budget`` steps; wall times in seconds."""
    mc = dict(cfg['methods'][method], seeds=[0])
    sc = {'out': str(root / f'runs_{budget}'), 'results': str(root / f'results_{budget}'),
          'workers': workers, 'tasks': {t: {'timesteps': budget} for t in cfg['tasks']},
          'methods': {method: mc}, 'grid': {}, 'train_args': list(cfg.get('train_args') or []),
          'env': dict(cfg.get('env') or {})}
    path = root / f'sweep_{budget}.yaml'
    path.write_text(yaml.safe_dump(sc))
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    rc = sweep_main([str(path)])
    wall = time.perf_counter() - t0
    state = json.loads((Path(sc['out']) / 'sweep_state.json').read_text())
    trials = {k.split('/')[0]: round(float(v['wall_s']), 2) for k, v in state.items()}
    status = {k.split('/')[0]: v.get('status') for k, v in state.items()}
    print(f'budget {budget}: sweep {wall:.1f} s, trials {trials}, status {status}', flush=True)
    return {'budget': budget, 'exit_status': rc, 'sweep_wall_s': round(wall, 2),
            'trial_wall_s': trials, 'trial_status': status,
            'overhead_s': round(wall - max(trials.values()), 2),
            'load_avg_before': load0, 'load_avg_after': os.getloadavg()}


def list_schedule(durations: list[float], workers: int) -> float:
    """Makespan of ``durations`` run in order, each on the first free one of ``workers``."""
    free = [0.0] * workers
    for d in durations:
        heapq.heappush(free, heapq.heappop(free) + d)
    return max(free)


def main(argv: list[str] | None = None) -> int:
    """Run the short sweeps, fit, project; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--config', default='config/sweep.yaml')
    ap.add_argument('--method', default='coopt_mb')
    ap.add_argument('--seeds', type=int, default=5, help='seeds of the projected sweep')
    ap.add_argument('--budgets', type=int, nargs='+', default=[98304, 196608])
    ap.add_argument('--workers', type=int, default=2)
    ap.add_argument('--out', default='out/bench_sweep_projection.json')
    args = ap.parse_args(argv)
    cfg = load_sweep(Path(args.config))
    if args.method not in cfg['methods']:
        raise SystemExit(f'--method {args.method}: not a method of {args.config} '
                         f'({sorted(cfg["methods"])})')
    budgets = sorted({max(ROLLOUT, round(b / ROLLOUT) * ROLLOUT) for b in args.budgets})
    if len(budgets) < 2:
        raise SystemExit('--budgets: give two or more different budgets (the fit needs two)')
    with tempfile.TemporaryDirectory() as tmp:
        runs = [short_sweep(cfg, args.method, b, args.workers, Path(tmp)) for b in budgets]
    if any(r['exit_status'] for r in runs):
        print('a short sweep failed; no projection', file=sys.stderr)
        write_report({'runs': runs}, args.out)
        return 1
    fit = {}
    for task in cfg['tasks']:
        b = np.array([r['budget'] for r in runs], float)
        w = np.array([r['trial_wall_s'][task] for r in runs], float)
        c, a = np.polyfit(b, w, 1)
        fit[task] = {'fixed_s': round(float(a), 2), 's_per_step': float(c),
                     'steps_per_s': round(1.0 / c, 1) if c > 0 else None}
    full = dict(cfg, methods={args.method: dict(cfg['methods'][args.method],
                                                seeds=list(range(args.seeds)))})
    trials = expand(full)
    dur = [fit[t.task]['fixed_s'] + fit[t.task]['s_per_step'] * t.timesteps for t in trials]
    overhead = float(np.median([r['overhead_s'] for r in runs]))
    makespan = list_schedule(dur, args.workers) + overhead
    res = {'command': 'python benchmarks/bench_sweep_projection.py ' + ' '.join(
               argv if argv is not None else sys.argv[1:]),
           'machine': {'cores': os.cpu_count(), 'cpu': cpu_model()},
           'method': args.method, 'workers': args.workers, 'runs': runs, 'fit': fit,
           'projected': {'trials': [f'{t.key} ({t.timesteps} steps)' for t in trials],
                         'env_steps': int(sum(t.timesteps for t in trials)),
                         'trial_s': [round(d, 1) for d in dur],
                         'sweep_overhead_s': overhead,
                         'wall_h': round(makespan / 3600, 3),
                         'target_h': 1.0, 'met': bool(makespan <= 3600)}}
    for task, f in fit.items():
        print(f'{task:15s} fixed {f["fixed_s"]:6.1f} s, {f["steps_per_s"]} steps/s per trial '
              f'(two trials at once)')
    print(f'projected sweep: {len(trials)} trials, {res["projected"]["env_steps"]:,} env steps, '
          f'{args.workers} workers: {makespan / 3600:.2f} h (target 1 h)')
    write_report(res, args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
