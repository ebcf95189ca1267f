#!/usr/bin/env python3
"""The held-out goals a run found infeasible, replanned before/after in one process (issue 25).

    python benchmarks/bench_design_infeasible_ab.py [--runs docs/scenes/two_obstacles.json]
        [--out out/bench_design_infeasible_ab.json]
    python benchmarks/bench_design_infeasible_ab.py --task two_obstacles --region-goal 7 6
        --planner-seed 6 --repeats 2 --out out/seed7_goal6_repeats.json

A goal reaches the planner's global CMA-ES fallback only when no library start gave a plan;
on the held-out evaluations of ``docs/scenes/`` no plan ever came from it (no ``cma``
method among their feasible plans), so the goals the ``cma_tolx`` stop can change are the
infeasible ones. Each of them (task, goal and planner seed from the run's JSON) is planned
by :func:`origami_ros.design.plan_reach` twice in a row, CPU clock, one numba thread: before
(``cma_tolx`` 0: the time limit ends CMA-ES) and after (the shipped ``cma_tolx``), which goes
first alternating goal by goal (``--ab cma-local``: before = ``cma_local_mm`` 0, the global
CMA-ES always starting from the middle of the range, as before the fifth pass; ``--ab
patience``: before = ``design_search_patience`` 0, the design search of these goals' fragile
plans to its budget, as before the sixth pass). Writes per
goal: feasibility, method, final (closest) distance and CPU seconds of both. With
``--region-goal SEED I`` it plans instead the task's
region goal ``I`` of ``bench_design.py --seed SEED`` ``--repeats`` times per variant, alternately
(to tell a change from the CPU budget's scatter on one goal).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import numpy as np

import origami_ros.design.planner as planner
from origami_ros.design import plan_reach, scene_eval
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel

from _report import write_report

SHIPPED = planner.SETTINGS


def main(argv: list[str] | None = None) -> int:
    """Run the A/B (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--runs', default='docs/scenes/two_obstacles.json')
    ap.add_argument('--out', default='out/bench_design_infeasible_ab.json')
    ap.add_argument('--task', default='two_obstacles')
    ap.add_argument('--region-goal', type=int, nargs=2, metavar=('SEED', 'I'))
    ap.add_argument('--planner-seed', type=int, default=0)
    ap.add_argument('--repeats', type=int, default=2)
    ap.add_argument('--ab', choices=('cma-tolx', 'cma-local', 'patience'), default='cma-tolx',
                    help='before = cma_tolx 0 (cma-tolx), cma_local_mm 0: the global '
                         'CMA-ES start (cma-local), or design_search_patience 0: the design '
                         'search to its budget (patience)')
    a = ap.parse_args(argv)
    if a.region_goal:
        task = a.task
        rng = np.random.default_rng(a.region_goal[0])
        goal = load_task(task).goal_region.sample(rng, a.region_goal[1] + 1)[a.region_goal[1]]
        items = [{'goal_mm': goal.tolist(), 'planner_seed': a.planner_seed}] * a.repeats
    else:
        run = json.load(open(a.runs))
        task = run['task']
        items = [it for it in run['items'] if not it['feasible']]
    model = ForwardModel(5)
    scene_eval.use_cpu_clock()
    before = {'cma-tolx': {'cma_tolx': 0.0}, 'cma-local': {'cma_local_mm': 0.0},
              'patience': {'design_search_patience': 0}}[a.ab]
    variants = {'before': dataclasses.replace(SHIPPED, **before), 'after': SHIPPED}
    rows = []
    res = {'command': ' '.join(['python', 'benchmarks/bench_design_infeasible_ab.py',
                                *(argv if argv is not None else sys.argv[1:])]),
           'runs': None if a.region_goal else a.runs, 'task': task,
           'cma_tolx_after': SHIPPED.cma_tolx, 'ab': a.ab,
           'numba_threads': os.environ.get('NUMBA_NUM_THREADS'), 'cpu_clock': True,
           'load_avg_start': os.getloadavg(), 'goals': rows}
    try:
        for k, it in enumerate(items):
            row = {'goal_mm': it['goal_mm'], 'planner_seed': it['planner_seed']}
            for v in (list(variants) if k % 2 == 0 else list(variants)[::-1]):
                planner.SETTINGS = variants[v]
                c0 = time.process_time()
                pl = plan_reach(it['goal_mm'], task, seed=it['planner_seed'], model=model)
                row[v] = {'cpu_s': round(time.process_time() - c0, 3),
                          'feasible': bool(pl.feasible), 'method': pl.method,
                          'final_distance_mm': round(float(pl.final_distance_mm), 4),
                          'scenario_score': pl.stats.get('scenario_score'),
                          'stage_s': pl.stats.get('stage_s')}
            rows.append(row)
            print(k, {v: (row[v]['cpu_s'], row[v]['feasible'], row[v]['final_distance_mm'])
                      for v in variants}, flush=True)
            res['load_avg_end'] = os.getloadavg()
            write_report(res, a.out)
    finally:
        planner.SETTINGS = SHIPPED
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
