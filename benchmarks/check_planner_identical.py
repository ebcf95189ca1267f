#!/usr/bin/env python3
"""Whether the planner's path simulation gives bit for bit what it gave before the seventh pass.

    NUMBA_NUM_THREADS=1 python benchmarks/check_planner_identical.py [--goals 12] [--seed 100]
        [--tasks reach,one_obstacle,two_obstacles] [--out out/check_planner_identical7.json]

Plans the goals of ``bench_design.py --goals N`` (the same seeds, region and known-reachable
goals) with the planner as shipped, and every call of ``tendon_paths.simulate_paths`` made
on the way (every stage: library, robust, refine, waypoints, CMA-ES, scenario scoring, design
search) is also run as before the seventh pass (``benchmarks/_planner_before7.py``: the
Python loop over the path rows, the numpy segments of the clearance check) and every field of
its result (each ``Equilibrium`` field, the path clearance, the converged flags) compared with
``np.array_equal``. Since every planner stage only sees the planner's inputs and these
results, the plans are the same too where the (CPU-clock) time budgets end the same
generation (``bench_design_ab.py --ab seventh`` compares the plans). Exit status 1 if any
field of any call differs.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import fields

import numpy as np
from _planner_before7 import use_after, use_before
from bench_design import goal_sets

import origami_ros.design.design_search as m_ds
import origami_ros.design.library as m_lib
import origami_ros.design.polish as m_pol
import origami_ros.design.robust as m_rob
import origami_ros.design.scenarios as m_scn
import origami_ros.design.search as m_srch
import origami_ros.design.tendon_paths as tendon_paths
from origami_ros.design import plan_reach, scene_eval
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel

from _report import write_report

MODULES = (m_ds, m_lib, m_pol, m_rob, m_scn, m_srch)
SHIPPED = tendon_paths.simulate_paths


class Shadow:
    """``simulate_paths`` that also runs the before-version of every call and compares."""

    def __init__(self) -> None:
        self.calls = 0
        self.rows = 0
        self.bad: list = []
        self.cpu = {'after': 0.0, 'before': 0.0}

    def __call__(self, *args: object, **kw: object) -> tuple:
        """``simulate_paths(*args, **kw)`` as shipped, checked against the before-version."""
        use_after()
        t = time.process_time()
        new = SHIPPED(*args, **kw)
        self.cpu['after'] += time.process_time() - t
        use_before()
        t = time.process_time()
        old = SHIPPED(*args, **kw)
        self.cpu['before'] += time.process_time() - t
        use_after()
        self.calls += 1
        self.rows += int(np.asarray(args[2]).shape[0] * np.asarray(args[2]).shape[1])
        for f in fields(new[0]):
            a, b = np.asarray(getattr(new[0], f.name)), np.asarray(getattr(old[0], f.name))
            if a.shape != b.shape or not np.array_equal(a, b, equal_nan=True):
                self.bad.append((self.calls, f.name))
        for name, a, b in (('min_clearance', new[1], old[1]), ('converged', new[2], old[2])):
            if a.shape != b.shape or not np.array_equal(a, b, equal_nan=True):
                self.bad.append((self.calls, name))
        return new


def main(argv: list[str] | None = None) -> int:
    """Run the check (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--goals', type=int, default=12)
    ap.add_argument('--seed', type=int, default=100)
    ap.add_argument('--tasks', default='reach,one_obstacle,two_obstacles')
    ap.add_argument('--out', default='out/check_planner_identical7.json')
    a = ap.parse_args(argv)
    model = ForwardModel(5)
    scene_eval.use_cpu_clock()
    shadow = Shadow()
    for m in MODULES:
        m.simulate_paths = shadow
    res = {'command': ' '.join(['python', 'benchmarks/check_planner_identical.py',
                                *(argv if argv is not None else sys.argv[1:])]),
           'numba_threads': os.environ.get('NUMBA_NUM_THREADS'),
           'load_avg_start': os.getloadavg(), 'goals': []}
    try:
        for task in a.tasks.split(','):
            spec = load_task(task)
            for name, goals in goal_sets(model, spec, a.goals, a.seed):
                for i, g in enumerate(goals):
                    c0, b0 = shadow.calls, len(shadow.bad)
                    pl = plan_reach(g, spec, seed=i, model=model)
                    row = {'goal': f'{task}:{name}:{i}', 'calls': shadow.calls - c0,
                           'differing': shadow.bad[b0:], 'method': pl.method,
                           'score': pl.stats.get('scenario_score')}
                    res['goals'].append(row)
                    print(row, flush=True)
                res.update(calls=shadow.calls, rows=shadow.rows, differing=len(shadow.bad),
                           simulate_paths_cpu_s={k: round(v, 3) for k, v in shadow.cpu.items()},
                           load_avg_end=os.getloadavg())
                write_report(res, a.out)
    finally:
        for m in MODULES:
            m.simulate_paths = SHIPPED
    print(f'{shadow.calls} simulate_paths calls ({shadow.rows} path rows), '
          f'{len(shadow.bad)} differing fields; simulate_paths CPU s '
          f'{res["simulate_paths_cpu_s"]}')
    return 1 if shadow.bad else 0


if __name__ == '__main__':
    raise SystemExit(main())
