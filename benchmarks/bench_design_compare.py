#!/usr/bin/env python3
"""Before/after of two ``bench_design.py`` JSON files, goal by goal (issue 25).

    python benchmarks/bench_design_compare.py BEFORE.json AFTER.json [--replace EXTRA.json]
        [--out out/bench_design_compare.json]

Per task and goal set: feasible count, median / p95 / sum of the planner's CPU seconds a goal,
and the goals whose scenario score, method or feasibility changed (a score counted lower is
a goal made worse); then all goals together and the CPU seconds per stage. ``--replace``: the
task rows of another run that replace those of BEFORE (a rerun of a task).
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from _report import write_report


def _score(x: float | None) -> float:
    return -1.0 if x is None else float(x)


def compare(before: dict, after: dict) -> dict:
    """The comparison (module docstring) of two reports as a dict."""
    rows, cb_all, ca_all, stages = [], [], [], {}
    for task, sets in after['tasks'].items():
        for name, ra in sets.items():
            rb = before['tasks'][task][name]
            pb, pa = rb['per_goal'], ra['per_goal']
            cb, ca = np.asarray(pb['planner_cpu_s']), np.asarray(pa['planner_cpu_s'])
            cb_all += list(cb)
            ca_all += list(ca)
            changed = [{'goal': i, 'score': [sb, sa], 'method': [mb, ma], 'feasible': [fb, fa]}
                       for i, (sb, sa, mb, ma, fb, fa) in enumerate(zip(
                           pb['planner_score'], pa['planner_score'], pb['planner_method'],
                           pa['planner_method'], pb['planner_feasible'], pa['planner_feasible']))
                       if (sb, mb, fb) != (sa, ma, fa)]
            worse = sum(_score(c['score'][1]) < _score(c['score'][0]) or
                        (c['feasible'][0] and not c['feasible'][1]) for c in changed)
            rows.append({'task': task, 'goals': name,
                         'feasible': [int(sum(pb['planner_feasible'])),
                                      int(sum(pa['planner_feasible']))],
                         'median_cpu_s': [float(np.median(cb)), float(np.median(ca))],
                         'p95_cpu_s': [float(np.percentile(cb, 95)), float(np.percentile(ca, 95))],
                         'sum_cpu_s': [float(cb.sum()), float(ca.sum())],
                         'changed_goals': changed, 'worse_goals': int(worse)})
            for which, r in ((0, rb), (1, ra)):
                for k, v in r['stage_sum_s'].items():
                    stages.setdefault(k, [0.0, 0.0])[which] += v
    cb_all, ca_all = np.asarray(cb_all), np.asarray(ca_all)
    return {'rows': rows, 'all': {'median_cpu_s': [float(np.median(cb_all)),
                                                    float(np.median(ca_all))],
                                   'p95_cpu_s': [float(np.percentile(cb_all, 95)),
                                                 float(np.percentile(ca_all, 95))],
                                   'sum_cpu_s': [float(cb_all.sum()), float(ca_all.sum())]},
            'stage_sum_cpu_s': {k: [round(v[0], 2), round(v[1], 2)] for k, v in stages.items()},
            'load_avg': {'before': [before.get('load_avg_start'), before.get('load_avg_end')],
                         'after': [after.get('load_avg_start'), after.get('load_avg_end')]}}


def main(argv: list[str] | None = None) -> int:
    """Compare two reports (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('before')
    ap.add_argument('after')
    ap.add_argument('--replace', default=None)
    ap.add_argument('--out', default='out/bench_design_compare.json')
    a = ap.parse_args(argv)
    with open(a.before) as f:
        before = json.load(f)
    with open(a.after) as f:
        after = json.load(f)
    if a.replace:
        with open(a.replace) as f:
            before['tasks'].update(json.load(f)['tasks'])
    res = compare(before, after)
    res['command'] = ' '.join(['python', 'benchmarks/bench_design_compare.py',
                               *(argv if argv is not None else sys.argv[1:])])
    for r in res['rows']:
        print(f"{r['task']:14s} {r['goals']:16s} feasible {r['feasible'][0]}/{r['feasible'][1]}"
              f"  median {r['median_cpu_s'][0]:.3f} -> {r['median_cpu_s'][1]:.3f}"
              f"  p95 {r['p95_cpu_s'][0]:.2f} -> {r['p95_cpu_s'][1]:.2f}"
              f"  sum {r['sum_cpu_s'][0]:.1f} -> {r['sum_cpu_s'][1]:.1f}"
              f"  changed goals {len(r['changed_goals'])}, worse {r['worse_goals']}")
    al = res['all']
    print(f"all goals: median {al['median_cpu_s'][0]:.3f} -> {al['median_cpu_s'][1]:.3f}, "
          f"p95 {al['p95_cpu_s'][0]:.2f} -> {al['p95_cpu_s'][1]:.2f}, "
          f"sum {al['sum_cpu_s'][0]:.1f} -> {al['sum_cpu_s'][1]:.1f} CPU s")
    print('stage CPU s (before, after):', res['stage_sum_cpu_s'])
    write_report(res, a.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
