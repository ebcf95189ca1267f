#!/usr/bin/env python3
"""Where a slow goal's plan time goes: per planner stage and per function (issue 25).

    python benchmarks/profile_design.py [--goals two_obstacles:region:3,...] [--numpy-clearance]
        [--out out/profile_design.json]

Each goal (``task:set:index`` of ``bench_design.py --goals 12``'s seeded goals, ``set``
``region`` or ``known_reachable``) is planned once under cProfile with the planner's clock and
the profiler's in CPU seconds: the plan's ``stage_s`` and, summed over the whole plan, the CPU
seconds of the model's solves (``solve_many``, the numba kernel), the Python of following path
rows (``follow_rows``' own time), the collision check of the path rows, the implicit tip
Jacobians, the scenario scoring and CMA-ES's own bookkeeping. ``--numpy-clearance``: the rows
checked by the numpy ``collision.min_distance`` as before issue 25's kernel. For a goal that runs
the design search, ``design_search_trace``: (CPU s into the design search, best score of the
candidates scored so far) after every scoring, and ``final_score_at_s``: when the plan's score
was first reached (a design search that stopped right then could not be shorter).
"""
from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import time

import numpy as np
from bench_design import goal_set

import origami_ros.design.design_search as design_search_mod
import origami_ros.design.planner as planner_mod
import origami_ros.design.tendon_paths as tendon_paths
from origami_ros.design import plan_reach, scene_eval
from origami_ros.envs.collision import min_distance
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel

from _report import write_report

# the slowest goals of docs/bench_design_after2.json (the p95 of its 72 goals)
P95 = ('one_obstacle:region:7,two_obstacles:region:0,two_obstacles:region:3,'
       'two_obstacles:known_reachable:0,two_obstacles:region:7')
# (label, file suffix, function name, own time only)
PARTS = (('model solves (numba)', 'solver.py', 'solve_many', True),
         ('row following (Python)', 'forward.py', 'follow_rows', True),
         ('path collision check', 'tendon_paths.py', None, False),
         ('tip Jacobians', 'sensitivity.py', 'tip_jacobian', False),
         ('scenario scoring', 'scenarios.py', 'scenario_scores', False),
         ('CMA-ES bookkeeping', 'evolution_strategy.py', None, False))


def _parts(st: pstats.Stats) -> dict:
    out = {}
    for label, fname, func, own in PARTS:
        tot = 0.0
        for (f, _, name), (_, _, tt, ct, _) in st.stats.items():
            if label == 'path collision check':
                hit = name in ('arm_min_distance', 'min_distance') and (
                    'clearance_kernels' in f or 'collision.py' in f)
            elif label == 'CMA-ES bookkeeping':
                hit = fname in f and name in ('ask', 'tell')
            else:
                hit = f.endswith(fname) and name == func
            if hit:
                tot += tt if own else ct
        out[label] = round(tot, 3)
    return out


class _Trace:
    """Records the design search's scorings (CPU s since it started, best score so far)."""

    def __init__(self) -> None:
        self.t0 = None
        self.rows: list = []
        self._ds = planner_mod.design_search
        self._score = design_search_mod.scenario_scores
        planner_mod.design_search = self.design_search
        design_search_mod.scenario_scores = self.scores

    def design_search(self, *args: object, **kw: object) -> bool:
        self.t0 = time.process_time()
        return self._ds(*args, **kw)

    def scores(self, *args: object, **kw: object) -> np.ndarray:
        out = self._score(*args, **kw)
        best = max([r[1] for r in self.rows] + [float(np.nanmax(out))])
        self.rows.append((round(time.process_time() - self.t0, 3), best))
        return out

    def reached(self, score: float | None) -> float | None:
        hit = [t for t, s in self.rows if score is not None and s >= score]
        return hit[0] if hit else None


def main(argv: list[str] | None = None) -> int:
    """Profile the goals (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--goals', default=P95)
    ap.add_argument('--seed', type=int, default=100)
    ap.add_argument('--numpy-clearance', action='store_true')
    ap.add_argument('--out', default='out/profile_design.json')
    a = ap.parse_args(argv)
    model = ForwardModel(5)
    scene_eval.use_cpu_clock()
    if a.numpy_clearance:
        tendon_paths.arm_min_distance = min_distance
    plan_reach([-50.0, 0.0, 50.0], 'reach', model=model)         # JIT warm-up
    trace = _Trace()
    res = {'command': ' '.join(['python', 'benchmarks/profile_design.py',
                                *(argv if argv is not None else sys.argv[1:])]),
           'clock': 'cpu', 'load_avg_start': os.getloadavg(), 'goals': []}
    for item in a.goals.split(','):
        task, name, i = item.split(':')
        i = int(i)
        spec = load_task(task)
        goals = goal_set(model, spec, name, 12, a.seed)
        pr = cProfile.Profile(time.process_time)
        trace.rows = []
        c0 = time.process_time()
        pr.enable()
        pl = plan_reach(goals[i], spec, seed=i, model=model)
        pr.disable()
        cpu = time.process_time() - c0
        row = {'goal': item, 'cpu_s': round(cpu, 3), 'feasible': bool(pl.feasible),
               'method': pl.method, 'score': pl.stats.get('scenario_score'),
               'stage_s': pl.stats.get('stage_s'), 'parts_cpu_s': _parts(pstats.Stats(pr)),
               'design_search_trace': trace.rows,
               'final_score_at_s': trace.reached(pl.stats.get('scenario_score'))}
        res['goals'].append(row)
        print(row, flush=True)
    res['load_avg_end'] = os.getloadavg()
    write_report(res, a.out)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
