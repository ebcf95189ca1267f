#!/usr/bin/env python3
"""The design search's best score generation by generation, on the goals that run it (issue 25).

    python benchmarks/bench_design_generations.py
        [--goals one_obstacle:region:7:100:12,two_obstacles:region:0:100:12,...]
        [--design-search-s 6] [--patience 0] [--out out/bench_design_generations.json]

Each goal (``task:set:index:seed:goals``: goal ``index`` of ``bench_design_ab.py --seed seed
--goals goals``, set ``region`` or ``known_reachable``) is planned once, CPU clock, with
``design_search_patience`` ``--patience`` (default 0: the design search to its budget, as
before the sixth pass). Per design-search generation: CPU s into the plan and the best score
of its scored candidates (-1: none came within ``scenario_tol_mm``); the plan's score before
the design search (``plan_score``), the generations that scored above it and every earlier
one (``better_at``) and the longest run of generations without (``longest_plateau``, before
the last better one): the number of generations ``design_search_patience`` must exceed not
to cut these searches.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time

import numpy as np
from bench_design import goal_set

import origami_ros.design.design_search as dsm
import origami_ros.design.planner as planner
from origami_ros.design import plan_reach, scene_eval
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel

from _report import write_report

# the goals of bench_design_ab.py --goals 12 (seed 100) and --goals 8 --seed 7 that run the
# design search (docs/perf/bench_design_ab5_after.json, bench_design_ab5_seed7_after.json)
GOALS = ('one_obstacle:region:7:100:12,two_obstacles:region:0:100:12,'
         'two_obstacles:region:3:100:12,two_obstacles:region:7:100:12,'
         'two_obstacles:known_reachable:0:100:12,two_obstacles:known_reachable:4:100:12,'
         'two_obstacles:region:6:7:8,two_obstacles:region:7:7:8')


def main(argv: list[str] | None = None) -> int:
    """Run it (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--goals', default=GOALS)
    ap.add_argument('--design-search-s', type=float, default=6.0)
    ap.add_argument('--patience', type=int, default=0)
    ap.add_argument('--out', default='out/bench_design_generations.json')
    a = ap.parse_args(argv)
    model = ForwardModel(5)
    scene_eval.use_cpu_clock()
    planner.SETTINGS = dataclasses.replace(planner.SETTINGS,
                                           design_search_patience=a.patience)
    plan_reach([-50.0, 0.0, 50.0], 'reach', model=model)         # JIT warm-up
    gens: list = []
    t0 = [0.0]
    plan_score: list = [None]
    real_ds, real_refine, real_scores = planner.design_search, dsm.GoalSearch.refine, \
        dsm.scenario_scores

    def design_search(search: dsm.GoalSearch, *args: object, **kw: object) -> bool:
        plan_score[0] = search.scenario_score    # None: the design search scores it first
        return real_ds(search, *args, **kw)

    def refine(self: dsm.GoalSearch, S: np.ndarray, D: np.ndarray, method: str,
               **kw: object) -> tuple:
        if method == 'design-search':
            gens.append([round(time.process_time() - t0[0], 3), -1.0])
        return real_refine(self, S, D, method, **kw)

    def scores(*args: object, **kw: object) -> np.ndarray:
        out = real_scores(*args, **kw)
        if gens:
            gens[-1][1] = max(gens[-1][1], float(np.nanmax(out)))
        elif plan_score[0] is None:
            plan_score[0] = float(out[0])        # the design search scoring the plan itself
        return out

    planner.design_search, dsm.GoalSearch.refine, dsm.scenario_scores = \
        design_search, refine, scores
    res = {'command': ' '.join(['python', 'benchmarks/bench_design_generations.py',
                                *(argv if argv is not None else sys.argv[1:])]),
           'clock': 'cpu', 'numba_threads': os.environ.get('NUMBA_NUM_THREADS'),
           'load_avg_start': os.getloadavg(), 'goals': []}
    try:
        for item in a.goals.split(','):
            task, name, i, seed, n = item.split(':')
            i, seed, n = int(i), int(seed), int(n)
            spec = load_task(task)
            goals = goal_set(model, spec, name, n, seed)
            gens.clear()
            plan_score[0] = None
            t0[0] = time.process_time()
            pl = plan_reach(goals[i], spec, seed=i, model=model, design_search_s=a.design_search_s)
            ref = plan_score[0]
            better, top, plateau, last = [], -1.0 if ref is None else ref, 0, -1
            for g, (_, s) in enumerate(gens):
                if s > top:
                    better.append(g)
                    plateau = max(plateau, g - last - 1)
                    top, last = s, g
            row = {'goal': item, 'score': pl.stats.get('scenario_score'), 'method': pl.method,
                   'cpu_s': round(time.process_time() - t0[0], 3), 'plan_score': ref,
                   'generations': len(gens), 'better_at': better, 'longest_plateau': plateau,
                   'per_generation': gens.copy()}
            res['goals'].append(row)
            print({k: v for k, v in row.items() if k != 'per_generation'}, flush=True)
            res['load_avg_end'] = os.getloadavg()
            write_report(res, a.out)
    finally:
        planner.design_search, dsm.GoalSearch.refine, dsm.scenario_scores = \
            real_ds, real_refine, real_scores
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
