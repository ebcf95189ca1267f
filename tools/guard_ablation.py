#!/usr/bin/env python3
r"""Ablation of the command guard on the any-goal held-out goals (plans made once).

    python tools/guard_ablation.py --task two_obstacles --goals 200 --seed 2 \
        --variant off --variant shield.margin_mm=0.5,shield.ensemble_rel=0 ... \
        --out docs/any_goal/guard_ablation_two_obstacles.json

Plans ``--goals`` held-out goals exactly as ``python -m origami_ros.design.evaluate`` does (the
same seeds, so the same plans), then runs the task's any-goal checkpoint on the feasible ones,
on the exact model and on the randomised arms of ``config/training.yaml``, once per variant:
``off`` (the policy alone) or comma-separated ``SECTION.KEY=VALUE`` overrides of
``config/safety_shield.yaml`` (``default``: the file as it is). Prints one line per variant and
writes JSON (atomic).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from origami_ros.coopt.checkpoint import load_policy
from origami_ros.design.evaluate import parse_guard_set
from origami_ros.design.goal_library import plan_goals
from origami_ros.design.rollout import run_policy
from origami_ros.envs.randomisation import Randomisation
from origami_ros.envs.tasks import load_task
from origami_ros.guard.command_guard import guard_for_task
from origami_ros.guard.settings import load_guard_settings
from origami_ros.locate import default_checkpoint, load_config


def _row(r: dict) -> dict:
    return {'success': int(r['success'].sum()), 'n': int(len(r['success'])),
            'collisions': int(r['collided'].sum()),
            'median_final_distance_mm': float(np.median(r['final_distance_mm']))}


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--task', required=True)
    ap.add_argument('--goals', type=int, default=200)
    ap.add_argument('--seed', type=int, default=2)
    ap.add_argument('--variant', action='append', required=True)
    ap.add_argument('--out', required=True)
    a = ap.parse_args(argv)
    spec = load_task(a.task)
    policy = load_policy(default_checkpoint(a.task, 'any_goal'), n_modules=spec.n_modules)
    goals = spec.goal_region.sample(np.random.default_rng(a.seed), a.goals)
    plans = [p for p in plan_goals(a.task, goals, spec.n_modules, seed=a.seed, time_limit_s=10.0)
             if p.feasible]
    rnd = Randomisation.from_config({**(load_config('training').get('randomisation') or {}),
                                     'enabled': True})
    out = {'task': a.task, 'goals': a.goals, 'seed': a.seed, 'planner_feasible': len(plans),
           'randomisation': rnd.as_dict(), 'variants': {}}
    for v in a.variant:
        if v == 'off':
            guard = None
        else:
            over = parse_guard_set([] if v == 'default' else v.split(','))
            guard = guard_for_task(spec, *load_guard_settings(over))
        exact = _row(run_policy(policy, plans, spec, guard=guard))
        rand = _row(run_policy(policy, plans, spec, rnd, a.seed, guard=guard))
        out['variants'][v] = {'exact': exact, 'randomised': rand,
                              'guard': guard.settings() if guard is not None else None}
        print(f'{a.task} {v}: exact {exact["success"]}/{exact["n"]}, {exact["collisions"]} '
              f'collisions; randomised {rand["success"]}/{rand["n"]}, {rand["collisions"]} '
              f'collisions, median {rand["median_final_distance_mm"]:.2f} mm', flush=True)
    path = Path(a.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_text(json.dumps(out, indent=2))
    tmp.replace(path)
    return 0


if __name__ == '__main__':
    sys.exit(main())
