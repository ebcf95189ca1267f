"""Held-out evaluation of an any-goal checkpoint: planner, closed loop and open loop.

    python -m origami_ros.design.evaluate --task one_obstacle --goals 200 --seed 2
        [--checkpoint DIR] [--out out/any_goal_eval/one_obstacle.json] [--plot FILE]

Draws ``--goals`` uniform goals from the task's ``goal_region`` with ``--seed`` (the training
library used seed 1), plans each, and on the planner-feasible ones runs (a) the checkpoint's
deterministic policy in closed loop and (b) the plan's ``tendon_path`` open loop, both in the
training environment's dynamics on the exact model, and both again on randomised arms (the
model errors of ``randomisation`` in ``config/training.yaml``, enabled or not there: the arm
differs from the design the policy and the plan assume). Reports the planner's feasible count
and, for each, success rate, median and 95th-percentile final distance and collisions.
Writes JSON (atomic) and optionally a histogram of the final distances (PNG).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import matplotlib
import numpy as np

from origami_ros.coopt.checkpoint import load_policy
from origami_ros.envs.randomisation import Randomisation
from origami_ros.envs.tasks import load_task
from origami_ros.paths import default_checkpoint, load_config

from .goal_library import plan_goals
from .rollout import run_open_loop, run_policy


def _stats(r: dict) -> dict:
    d = r['final_distance_mm']
    return {'success': int(r['success'].sum()), 'n': len(d),
            'success_rate': float(r['success'].mean()) if len(d) else float('nan'),
            'median_final_distance_mm': float(np.median(d)) if len(d) else float('nan'),
            'p95_final_distance_mm': float(np.percentile(d, 95)) if len(d) else float('nan'),
            'collisions': int(r['collided'].sum())}


def evaluate(task: str, checkpoint, n_goals: int, seed: int, time_limit_s: float = 10.0
             ) -> tuple[dict, dict]:
    """Run the evaluation (module docstring); returns (summary, raw per-goal arrays)."""
    spec = load_task(task)
    policy = load_policy(checkpoint, n_modules=spec.n_modules)
    goals = spec.goal_region.sample(np.random.default_rng(seed), n_goals)
    t0 = time.perf_counter()
    plans = plan_goals(task, goals, spec.n_modules, seed=seed, time_limit_s=time_limit_s)
    plan_wall = time.perf_counter() - t0
    ok = [p for p in plans if p.feasible]
    summary = {'task': task, 'checkpoint': str(checkpoint), 'goals': n_goals, 'seed': seed,
               'planner_feasible': len(ok),
               'plan_s_median': float(np.median([p.solve_s for p in plans])),
               'plan_wall_s': plan_wall, 'load_avg': os.getloadavg()}
    raw = {'goals': goals, 'feasible': np.array([p.feasible for p in plans])}
    if ok:
        closed = run_policy(policy, ok, spec)
        open_ = run_open_loop(ok, spec)
        summary['closed_loop'] = _stats(closed)
        summary['open_loop'] = _stats(open_)
        rnd = Randomisation.from_config({**(load_config('training').get('randomisation') or {}),
                                         'enabled': True})
        if rnd is not None:
            summary['randomisation'] = rnd.as_dict()
            summary['closed_loop_randomised'] = _stats(run_policy(policy, ok, spec, rnd, seed))
            summary['open_loop_randomised'] = _stats(run_open_loop(ok, spec, rnd, seed))
        raw['closed_final_distance_mm'] = closed['final_distance_mm']
        raw['open_final_distance_mm'] = open_['final_distance_mm']
    return summary, raw


def plot_distances(raw: dict, path, title: str) -> None:
    """Histogram of final distances, closed vs open loop (PNG, atomic)."""
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415 - lazy: after choosing the Agg backend
    fig, ax = plt.subplots(figsize=(6, 3.5))
    bins = np.logspace(-2, 2.5, 40)
    for k, lab in (('closed_final_distance_mm', 'policy (closed loop)'),
                   ('open_final_distance_mm', 'plan tendon_path (open loop)')):
        if k in raw:
            ax.hist(np.maximum(raw[k], 1e-2), bins=bins, alpha=0.6, label=lab)
    ax.axvline(3.0, color='k', lw=1, ls='--', label='3 mm success')
    ax.set_xscale('log')
    ax.set_xlabel('final distance to goal (mm)')
    ax.set_ylabel('goals')
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = str(path) + '.tmp.png'
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)


def main(argv=None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--task', required=True)
    ap.add_argument('--goals', type=int, default=200)
    ap.add_argument('--seed', type=int, default=2)
    ap.add_argument('--checkpoint', default=None)
    ap.add_argument('--out', default=None)
    ap.add_argument('--plot', default=None)
    a = ap.parse_args(argv)
    ck = a.checkpoint or default_checkpoint(a.task, 'any_goal')
    summary, raw = evaluate(a.task, ck, a.goals, a.seed)
    out = Path(a.out or f'out/any_goal_eval/{a.task}.json')
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + '.tmp')
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(out)
    if a.plot:
        plot_distances(raw, a.plot,
                       f'{a.task}: {summary["planner_feasible"]} planner-feasible goals')
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
