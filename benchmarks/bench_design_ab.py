#!/usr/bin/env python3
"""Planner before/after in one process, goal by goal alternately (issue 25, planner row).

    python benchmarks/bench_design_ab.py [--tasks reach,one_obstacle,two_obstacles]
        [--goals 12] [--seed 100]
        [--ab seventh|sixth|fifth|cma-local|jacobians|cma-tolx|clearance]
        [--out-before out/bench_design_ab_before.json]
        [--out-after out/bench_design_ab_after.json]

The goals of ``bench_design.py --no-ce --cpu-clock`` (same seeds, region and known-reachable
goals), each planned twice in a row by :func:`origami_ros.design.plan_reach` with the
planner's clock in CPU seconds: once as before and once as shipped, which goes first
alternating goal by goal, so that the machine's load falls on both alike. ``--ab`` says what
"before" is: ``seventh`` (default): the path simulation as before the seventh pass
(``benchmarks/_planner_before7.py``: ``ForwardModel.follow_rows`` a Python loop of one
``solve_many`` call per row, the clearance check's segments by the numpy
``collision.arm_segments``) instead of every row in one kernel call and the compiled
segments (the same numbers: ``check_planner_identical.py``); ``sixth``: the design search
without its patience stop (``design_search_patience`` 0, as before the sixth pass: only the
budget, the deadline or a perfect score end it) instead of stopping after 24 generations in a
row without a better score; ``fifth``: both changes of the fifth pass undone (``cma-local`` and
``jacobians``), i.e. the planner as before it; ``jacobians``: ``GoalSearch.refine`` evaluates
every candidate's tip Jacobian every iteration (``reuse_jacobians`` False) instead of keeping
a rejected candidate's; ``cma-local``: the global CMA-ES fallback always starts from the
middle of the range (``cma_local_mm`` 0, as before the fifth pass) instead of at the closest
collision-free candidate of the earlier stages; ``cma-tolx``: the global CMA-ES fallback
without its convergence stop (``cma_tolx`` 0, as before the fourth pass: only the time limit
ends it); ``clearance``:
``simulate_paths`` checks its rows with the numpy ``collision.min_distance`` (as before the
third pass) instead of the compiled ``envs.clearance_kernels.arm_min_distance``. Writes two
JSON files in ``bench_design.py``'s format (compare them with ``bench_design_compare.py``).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import _planner_before7 as before7
import numpy as np
from bench_design import goal_sets, score_summary, stage_sums, summary
from tqdm import tqdm

import origami_ros.design.planner as planner
import origami_ros.design.search as search
import origami_ros.design.tendon_paths as tendon_paths
from origami_ros.design import plan_reach, scene_eval
from origami_ros.envs.collision import min_distance
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel

from _report import write_report

SHIPPED = tendon_paths.arm_min_distance
SHIPPED_SETTINGS = planner.SETTINGS
SHIPPED_REFINE = search.GoalSearch.refine


def _refine_every_jacobian(self: search.GoalSearch, *args: object, **kw: object) -> tuple:
    """``GoalSearch.refine`` as before the fifth pass: every Jacobian every iteration."""
    kw['reuse_jacobians'] = False
    return SHIPPED_REFINE(self, *args, **kw)


VARIANTS = ('before', 'after')
AB = ('seventh', 'sixth', 'fifth', 'cma-local', 'jacobians', 'cma-tolx', 'clearance')


def use(variant: str, ab: str) -> None:
    """Set the planner up as ``variant`` ('before' or 'after') of the A/B ``ab``."""
    tendon_paths.arm_min_distance = SHIPPED
    planner.SETTINGS = SHIPPED_SETTINGS
    search.GoalSearch.refine = SHIPPED_REFINE
    before7.use_after()
    if variant == 'before' and ab == 'seventh':
        before7.use_before()
    if variant == 'before' and ab == 'sixth':
        planner.SETTINGS = dataclasses.replace(SHIPPED_SETTINGS, design_search_patience=0)
    if variant == 'before' and ab in ('jacobians', 'fifth'):
        search.GoalSearch.refine = _refine_every_jacobian
    if variant == 'before' and ab == 'fifth':
        planner.SETTINGS = dataclasses.replace(SHIPPED_SETTINGS, cma_local_mm=0.0)
    if variant == 'before' and ab == 'clearance':
        tendon_paths.arm_min_distance = min_distance
    elif variant == 'before' and ab == 'cma-tolx':
        planner.SETTINGS = dataclasses.replace(SHIPPED_SETTINGS, cma_tolx=0.0)
    elif variant == 'before' and ab == 'cma-local':
        planner.SETTINGS = dataclasses.replace(SHIPPED_SETTINGS, cma_local_mm=0.0)



def warmed_model(ab: str) -> ForwardModel:
    """The benches' 5-module model, with the CPU clock on and both variants JIT-warmed.

    Each variant of ``ab`` plans one goal once (not timed); the variant left in use is the last
    of :data:`VARIANTS`.
    """
    model = ForwardModel(5)
    scene_eval.use_cpu_clock()
    for v in VARIANTS:
        use(v, ab)
        plan_reach([-50.0, 0.0, 50.0], 'reach', model=model)
    return model


def main(argv: list[str] | None = None) -> int:
    """Run the A/B (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--goals', type=int, default=12)
    ap.add_argument('--seed', type=int, default=100)
    ap.add_argument('--tasks', default='reach,one_obstacle,two_obstacles')
    ap.add_argument('--ab', choices=AB, default='seventh')
    ap.add_argument('--out-before', default='out/bench_design_ab_before.json')
    ap.add_argument('--out-after', default='out/bench_design_ab_after.json')
    a = ap.parse_args(argv)
    model = warmed_model(a.ab)
    cmd = ' '.join(['python', 'benchmarks/bench_design_ab.py',
                    *(argv if argv is not None else sys.argv[1:])])
    res = {v: {'goals_per_task': a.goals, 'seed': a.seed, 'cores_used': 1,
               'machine_cores': os.cpu_count(),
               'numba_threads': os.environ.get('NUMBA_NUM_THREADS'), 'cpu_clock': True,
               'variant': v, 'ab': a.ab, 'tasks': {}, 'command': cmd,
               'load_avg_start': os.getloadavg()}
           for v in VARIANTS}
    k = 0
    try:
        for task in a.tasks.split(','):
            spec = load_task(task)
            for name, goals in goal_sets(model, spec, a.goals, a.seed):
                rec = {v: {'pc': [], 'pt': [], 'pf': [], 'pd': [], 'sc': [], 'me': [], 'st': []}
                       for v in VARIANTS}
                for i, g in enumerate(tqdm(goals, desc=f'{task} {name}')):
                    order = list(VARIANTS) if k % 2 == 0 else list(VARIANTS)[::-1]
                    k += 1
                    for v in order:
                        use(v, a.ab)
                        c0 = time.process_time()
                        pl = plan_reach(g, spec, seed=i, model=model)
                        r = rec[v]
                        r['pc'].append(time.process_time() - c0)
                        r['pt'].append(pl.solve_s)
                        r['pf'].append(bool(pl.feasible))
                        r['pd'].append(pl.final_distance_mm)
                        r['sc'].append(pl.stats.get('scenario_score'))
                        r['me'].append(pl.method)
                        r['st'].append(pl.stats.get('stage_s'))
                for v, r in rec.items():
                    res[v]['tasks'].setdefault(task, {})[name] = {
                        'planner': summary(r['pt'], r['pf']),
                        'planner_cpu': summary(r['pc'], r['pf']),
                        'planner_final_distance_mm_median': float(np.median(r['pd'])),
                        'planner_scores': score_summary(r['sc'], r['pf']),
                        'per_goal': {'goal_mm': np.round(goals, 3).tolist(),
                                     'planner_s': r['pt'], 'planner_feasible': r['pf'],
                                     'planner_score': r['sc'], 'planner_method': r['me'],
                                     'planner_stage_s': r['st'], 'planner_cpu_s': r['pc']},
                        'stage_sum_s': stage_sums(r['st'])}
                    res[v]['load_avg_end'] = os.getloadavg()
                    write_report(res[v], a.out_before if v == 'before' else a.out_after)
    finally:
        use('after', a.ab)
    for v in VARIANTS:
        for task, sets in res[v]['tasks'].items():
            for name, r in sets.items():
                c = r['planner_cpu']
                print(f"{v:7s} {task:14s} {name:16s} {c['feasible']:>3d}/{c['n']:<3d} median "
                      f"{c['median_s']:.3f} p95 {c['p95_s']:.2f} CPU s")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
