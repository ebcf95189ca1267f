#!/usr/bin/env python3
"""One held-out goal of a task's walls, planned several ways: why a scene evaluation missed it.

    NUMBA_NUM_THREADS=1 python tools/scene_goal_probe.py --task two_obstacles --goal-index 11 \
        --out docs/scenes/two_obstacles_goal11.json

The goal is goal ``--goal-index`` of ``--goals`` region goals of seed ``--seed`` (as
``scene_eval --task-walls`` and ``design/evaluate.py`` draw them). It is planned (``plan_reach``,
CPU-second time limits as ``scene_eval --cpu-clock``) on the task's walls as a scene and as the
task's rectangles, with the planner seed and time limit of each ``--variants`` entry
(``obstacles:seed:limit_s``), and every feasible plan is driven by the model-based guarded loop
(``scene_eval.run_plan_guarded``). JSON: one row per variant (method, final distance, scenario
score, CPU time, the loop's final distance).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from origami_ros.design import plan_reach
from origami_ros.design.scene_eval import _guard, run_plan_guarded, use_cpu_clock
from origami_ros.design.scene_plan import spec_with_scene
from origami_ros.envs.scene import task_scene
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--task', default='two_obstacles')
    ap.add_argument('--goal-index', type=int, default=11)
    ap.add_argument('--goals', type=int, default=200)
    ap.add_argument('--seed', type=int, default=2, help='goal seed')
    ap.add_argument('--variants', default='scene:0:10,rect:0:10,scene:0:20,scene:13:10,scene:1:10',
                    help='obstacles (scene|rect):planner seed:time limit (CPU s), comma-separated')
    ap.add_argument('--out', required=True)
    a = ap.parse_args(argv)
    use_cpu_clock()
    base = load_task(a.task)
    model = ForwardModel(n_modules=base.n_modules)
    goal = base.goal_region.sample(np.random.default_rng(a.seed), a.goals)[a.goal_index]
    specs = {'scene': spec_with_scene(base, task_scene(a.task)), 'rect': base}
    rows = []
    for v in a.variants.split(','):
        kind, seed, limit = v.split(':')
        spec = specs[kind]
        c0 = time.process_time()
        p = plan_reach(goal, spec, seed=int(seed), time_limit_s=float(limit), model=model)
        cpu = time.process_time() - c0
        r = run_plan_guarded(p, spec, _guard(spec)) if p.feasible else None
        row = {'obstacles': kind, 'planner_seed': int(seed), 'time_limit_cpu_s': float(limit),
               'method': p.method, 'feasible': bool(p.feasible), 'plan_cpu_s': round(cpu, 2),
               'plan_final_distance_mm': round(float(p.final_distance_mm), 4),
               'min_clearance_mm': round(float(p.min_clearance_mm), 4),
               'scenario_score': p.stats.get('scenario_score'),
               'model_loop_final_distance_mm': (None if r is None else
                                                round(float(r['final_distance_mm'][0]), 4)),
               'model_loop_collided': None if r is None else bool(r['collided'][0])}
        print(json.dumps(row), file=sys.stderr, flush=True)
        rows.append(row)
    out = {'command': 'python tools/scene_goal_probe.py ' + ' '.join(
               sys.argv[1:] if argv is None else argv),
           'task': a.task, 'goal_index': a.goal_index, 'goal_mm': goal.round(4).tolist(),
           'numba_threads': os.environ.get('NUMBA_NUM_THREADS'),
           'load_avg': [round(x, 2) for x in os.getloadavg()], 'rows': rows}
    path = Path(a.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + '.partial')
    tmp.write_text(json.dumps(out, indent=1) + '\n')
    tmp.replace(path)
    return 0


if __name__ == '__main__':
    sys.exit(main())
