#!/usr/bin/env python3
"""When the design search reaches each score, before/after, goal by goal alternately (issue 25).

    python benchmarks/bench_design_trace_ab.py [--ab jacobians] [--repeats 2]
        [--goals one_obstacle:region:7,two_obstacles:region:0,two_obstacles:region:3,...]
        [--design-search-s 6] [--out out/bench_design_trace_ab.json]

A fragile goal's design search runs to its CPU budget, so whether a budget-bound goal keeps its
score in ``bench_design_ab.py`` depends on how many generations fit into the 6 s on that run.
Where the A/B's change keeps the design search's sequence bit for bit (``--ab jacobians``:
the same refinements with fewer Jacobians), the way to compare is when each score is first
reached: every goal (``task:set:index`` of ``bench_design.py``'s seeded goals) is planned
``--repeats`` times per variant of ``bench_design_ab.py``'s ``--ab`` (which goes first
alternating), CPU clock, recording after every scoring of the design search the CPU seconds
into it and the best score so far (``profile_design.py``'s trace, without the profiler), the
number of generations and the plan's score.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from bench_design import goal_set
from bench_design_ab import AB, VARIANTS, use, warmed_model
from profile_design import P95, _Trace

from origami_ros.design import plan_reach
from origami_ros.envs.tasks import load_task

from _report import write_report


def main(argv: list[str] | None = None) -> int:
    """Run the A/B (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--goals', default=P95)
    ap.add_argument('--seed', type=int, default=100)
    ap.add_argument('--ab', default='jacobians', choices=AB)
    ap.add_argument('--repeats', type=int, default=2)
    ap.add_argument('--design-search-s', type=float, default=None)
    ap.add_argument('--out', default='out/bench_design_trace_ab.json')
    a = ap.parse_args(argv)
    model = warmed_model(a.ab)
    trace = _Trace()
    kw = {} if a.design_search_s is None else {'design_search_s': a.design_search_s}
    res = {'command': ' '.join(['python', 'benchmarks/bench_design_trace_ab.py',
                                *(argv if argv is not None else sys.argv[1:])]),
           'ab': a.ab, 'clock': 'cpu', 'numba_threads': os.environ.get('NUMBA_NUM_THREADS'),
           'load_avg_start': os.getloadavg(), 'goals': []}
    k = 0
    try:
        for item in a.goals.split(','):
            task, name, i = item.split(':')
            i = int(i)
            spec = load_task(task)
            goals = goal_set(model, spec, name, 12, a.seed)
            row = {'goal': item, **{v: [] for v in VARIANTS}}
            for _ in range(a.repeats):
                for v in (VARIANTS if k % 2 == 0 else VARIANTS[::-1]):
                    use(v, a.ab)
                    trace.rows = []
                    c0 = time.process_time()
                    pl = plan_reach(goals[i], spec, seed=i, model=model, **kw)
                    row[v].append({'cpu_s': round(time.process_time() - c0, 3),
                                   'method': pl.method,
                                   'score': pl.stats.get('scenario_score'),
                                   'design_search_s': (pl.stats.get('stage_s') or {}).get(
                                       'design-search'),
                                   'scorings': len(trace.rows),
                                   'final_score_at_s': trace.reached(
                                       pl.stats.get('scenario_score')),
                                   'trace': trace.rows})
                k += 1
            res['goals'].append(row)
            print(item, {v: [(r['cpu_s'], r['score'], r['final_score_at_s']) for r in row[v]]
                         for v in VARIANTS}, flush=True)
            res['load_avg_end'] = os.getloadavg()
            write_report(res, a.out)
    finally:
        use('after', a.ab)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
