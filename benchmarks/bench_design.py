#!/usr/bin/env python3
"""Inverse design: plan time and feasible fraction, planner vs naive cross-entropy.

    python benchmarks/bench_design.py [--goals 50] [--seed 100] [--ce-time 5]
        [--out out/bench_design.json]

Per task (``reach``, ``one_obstacle``, ``two_obstacles``), in one process on one core:

- **region goals**: ``--goals`` uniform goals from the task's ``goal_region`` (seeded). Not all of
  them are reachable; both methods run on the same goals.
- **known reachable goals**: ``--goals`` tips of forward solves whose straight path from
  ``D = 0`` is collision-free, inside the region (random perturbations of library entries,
  another seed): a design that reaches each exists, so every one of them should be planned.

Times: wall clock (what a user waits, inflated by the load of a shared machine) and process
CPU time (the cost on one core). Methods: :func:`origami_ros.design.plan_reach` (time limit
10 s) and the naive baseline, a
cross-entropy search over the normalised (S, D) with straight paths (population 64, 10 %
elite, Gaussian refit, ``--ce-time`` s a goal), both judged by the same rule (final tip within
3 mm, no collision along the path). Prints a table and writes JSON (``_report.write_report``).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from origami_ros.design import load_library, plan_reach, simulate_paths, waypoint_path
from origami_ros.design.planner import SCENARIO_GOOD
from origami_ros.design.tendon_paths import pad_paths
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel

from _report import write_report

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence

    from origami_ros.envs.tasks import TaskSpec

TASKS = ('reach', 'one_obstacle', 'two_obstacles')


def cross_entropy(goal: np.ndarray, spec: TaskSpec, model: ForwardModel, seed: int, time_s: float,
                  pop: int = 64, elite: int = 6) -> tuple[bool, float, float]:
    """Naive CE over normalised (S, D): returns (feasible, best distance, wall seconds)."""
    t0 = time.perf_counter()
    p = model.params
    nS = model.n_stiffness
    lo = np.concatenate([np.full(nS, p.s_min), np.zeros(3)])
    hi = np.concatenate([np.full(nS, p.s_max), np.full(3, p.d_max)])
    rng = np.random.default_rng(seed)
    mu, sd = np.zeros(nS + 3), np.full(nS + 3, 0.577)
    best = np.inf
    while time.perf_counter() - t0 < time_s:
        X = np.clip(mu + sd * rng.standard_normal((pop, nS + 3)), -1.0, 1.0)
        z = lo + (X + 1.0) * 0.5 * (hi - lo)
        paths = pad_paths([waypoint_path(d) for d in z[:, nS:]])
        eq, mc, conv = simulate_paths(model, z[:, :nS], paths, spec.obstacles)
        dist = np.linalg.norm(eq.tip_position - goal, axis=1)
        ok = conv & (mc > 0)
        f = np.where(ok, dist, dist + 100.0)
        if ok.any():
            best = min(best, float(dist[ok].min()))
        if best < spec.success_mm:
            return True, best, time.perf_counter() - t0
        e = X[np.argsort(f)[:elite]]
        mu, sd = e.mean(axis=0), np.maximum(e.std(axis=0), 0.02)
    return False, best, time.perf_counter() - t0


def known_reachable(model: ForwardModel, spec: TaskSpec, n: int, seed: int) -> np.ndarray:
    """Tips of collision-free straight-path forward solves inside the region, (n, 3) mm."""
    lib = load_library(spec.name, model.n)
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        i = rng.integers(len(lib), size=32)
        S = np.clip(lib.stiffness[i] + 0.25 * rng.standard_normal((32, model.n_stiffness)),
                    0.4, 2.5)
        D = np.clip(lib.displacement[i] + 15.0 * rng.standard_normal((32, 3)), 0.0, 170.0)
        paths = pad_paths([waypoint_path(d) for d in D])
        eq, mc, conv = simulate_paths(model, S, paths, spec.obstacles)
        t = eq.tip_position
        inside = np.all((t >= spec.goal_region.lo) & (t <= spec.goal_region.hi), axis=1)
        out += list(t[conv & (mc > 0) & inside])
    return np.array(out[:n])



def goal_set(model: ForwardModel, spec: TaskSpec, name: str, n: int, seed: int) -> np.ndarray:
    """The bench's ``n`` goals of one kind, (n, 3) mm.

    ``'region'``: the task's goal region sampled with ``seed``; ``'known_reachable'``:
    :func:`known_reachable` with ``seed + 1``.
    """
    if name == 'region':
        return spec.goal_region.sample(np.random.default_rng(seed), n)
    return known_reachable(model, spec, n, seed + 1)


def goal_sets(model: ForwardModel, spec: TaskSpec, n: int,
              seed: int) -> tuple[tuple[str, np.ndarray], ...]:
    """``(name, goals)`` of both kinds of :func:`goal_set`, region first."""
    return tuple((name, goal_set(model, spec, name, n, seed))
                 for name in ('region', 'known_reachable'))


def summary(times: Sequence[float], feas: Sequence[bool]) -> dict:
    """Plan times (s) and feasibility of one method's goals: counts, median, p95, mean."""
    t = np.asarray(times)
    return {'feasible': int(np.sum(feas)), 'n': len(feas),
            'feasible_fraction': float(np.mean(feas)), 'median_s': float(np.median(t)),
            'p95_s': float(np.percentile(t, 95)), 'mean_s': float(t.mean())}


def score_summary(scores: Sequence[float | None], feas: Sequence[bool]) -> dict:
    """Scenario scores of the feasible plans: mean, and how many are rated robust (>= 0.75)."""
    s = np.array([x if (x is not None and f) else np.nan for x, f in zip(scores, feas)])
    return {'n': len(s), 'mean': float(np.nanmean(s)) if np.isfinite(s).any() else None,
            'rated_robust': int(np.sum(s >= SCENARIO_GOOD)), 'scored': int(np.isfinite(s).sum())}


def stage_sums(stage_s: Iterable[dict | None]) -> dict:
    """Seconds per planner stage summed over the goals (where the planner reports them)."""
    out: dict = {}
    for d in stage_s:
        for k, v in (d or {}).items():
            out[k] = round(out.get(k, 0.0) + v, 3)
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--goals', type=int, default=50)
    ap.add_argument('--seed', type=int, default=100)
    ap.add_argument('--ce-time', type=float, default=5.0)
    ap.add_argument('--tasks', default=','.join(TASKS))
    ap.add_argument('--no-ce', action='store_true',
                    help='planner only (no cross-entropy baseline): the before/after planner runs')
    ap.add_argument('--cpu-clock', action='store_true',
                    help="the planner's deadlines count this process's CPU seconds, so that a "
                         'loaded machine does not cut its stages short (before/after runs)')
    ap.add_argument('--design-search-s', type=float, default=None,
                    help="plan_reach's design_search_s (default: config/planner.yaml's)")
    ap.add_argument('--out', default='out/bench_design.json')
    ap.add_argument('--plot', default=None, help='PNG: plan times and feasible fractions')
    a = ap.parse_args(argv)
    model = ForwardModel(5)
    if a.cpu_clock:
        from origami_ros.design import scene_eval  # noqa: PLC0415 - only with --cpu-clock
        scene_eval.use_cpu_clock()
    kw = {} if a.design_search_s is None else {'design_search_s': a.design_search_s}
    plan_reach([-50.0, 0.0, 50.0], 'reach', model=model)     # JIT warm-up, not timed
    res = {'goals_per_task': a.goals, 'seed': a.seed, 'ce_time_s': a.ce_time, 'cores_used': 1,
           'machine_cores': os.cpu_count(), 'numba_threads': os.environ.get('NUMBA_NUM_THREADS'),
           'cpu_clock': a.cpu_clock, 'design_search_s': a.design_search_s,
           'tasks': {}, 'command': ' '.join(['python', 'benchmarks/bench_design.py',
                                              *(argv if argv is not None else sys.argv[1:])]),
           'load_avg_start': os.getloadavg()}
    rows = []
    times: dict = {}
    for task in a.tasks.split(','):
        spec = load_task(task)
        r = {}
        for name, goals in goal_sets(model, spec, a.goals, a.seed):
            pt, pf, ct, cf, pd, pc, cc = [], [], [], [], [], [], []
            scores, methods, stage_s = [], [], []
            times[(task, name)] = (pc, cc)
            for i, g in enumerate(tqdm(goals, desc=f'{task} {name}')):
                c0 = time.process_time()
                pl = plan_reach(g, spec, seed=i, model=model, **kw)
                pc.append(time.process_time() - c0)
                pt.append(pl.solve_s)
                pf.append(pl.feasible)
                pd.append(pl.final_distance_mm)
                scores.append(pl.stats.get('scenario_score'))
                methods.append(pl.method)
                stage_s.append(pl.stats.get('stage_s'))
                if a.no_ce:
                    continue
                c0 = time.process_time()
                ok, _, s = cross_entropy(g, spec, model, seed=i, time_s=a.ce_time)
                cc.append(time.process_time() - c0)
                ct.append(s)
                cf.append(ok)
            r[name] = {'planner': summary(pt, pf), 'planner_cpu': summary(pc, pf),
                       'planner_final_distance_mm_median': float(np.median(pd)),
                       'planner_scores': score_summary(scores, pf),
                       'per_goal': {'goal_mm': np.round(goals, 3).tolist(), 'planner_s': pt,
                                    'planner_feasible': [bool(x) for x in pf],
                                    'planner_score': scores, 'planner_method': methods,
                                    'planner_stage_s': stage_s,
                                    'planner_cpu_s': pc, 'ce_cpu_s': cc,
                                    'ce_s': ct, 'ce_feasible': [bool(x) for x in cf]},
                       'stage_sum_s': stage_sums(stage_s)}
            if not a.no_ce:
                r[name].update({'cross_entropy': summary(ct, cf),
                                'cross_entropy_cpu': summary(cc, cf)})
            rows.append((task, name, r[name]))
        res['tasks'][task] = r
    res['load_avg_end'] = os.getloadavg()
    print(f"{'task':14s} {'goals':16s} {'method':14s} {'feasible':>9s} {'median s':>9s} "
          f"{'p95 s':>7s} {'median cpu s':>13s} {'p95 cpu s':>10s}")
    for task, name, r in rows:
        for m in ('planner',) if a.no_ce else ('planner', 'cross_entropy'):
            s = r[m]
            c = r[m + '_cpu']
            print(f"{task:14s} {name:16s} {m:14s} {s['feasible']:>4d}/{s['n']:<4d} "
                  f"{s['median_s']:9.3f} {s['p95_s']:7.2f} {c['median_s']:13.3f} "
                  f"{c['p95_s']:10.2f}")
    for task, name, r in rows:
        sc = r['planner_scores']
        print(f"{task:14s} {name:16s} scenario score mean {sc['mean']:.3f}, rated robust "
              f"{sc['rated_robust']}/{sc['n']}, stage CPU s (sum over goals) {r['stage_sum_s']}")
    write_report(res, a.out)
    if a.plot and not a.no_ce:
        plot(rows, times, a.plot)
    return 0


def plot(rows: list[tuple[str, str, dict]],
         times: dict[tuple[str, str], tuple[list[float], list[float]]], path: str) -> None:
    """Plan-time distributions (log scale) and feasible fractions, planner vs cross-entropy."""
    import matplotlib  # noqa: PLC0415 - lazy: only with --plot
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415 - after choosing the backend

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 3.8))
    labels, data, colors = [], [], []
    for task, name, _ in rows:
        pt, ct = times[(task, name)]
        labels += [f'{task} {name} planner', f'{task} {name} CE']
        data += [pt, ct]
        colors += ['tab:blue', 'tab:orange']
    bp = ax.boxplot(data, patch_artist=True, showfliers=True)
    for b, c in zip(bp['boxes'], colors):
        b.set_facecolor(c)
        b.set_alpha(0.6)
    ax.set_yscale('log')
    ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=6, rotation=90)
    ax.set_ylabel('CPU time per goal (s, one core)')
    ax.axhline(1.0, color='k', lw=0.8, ls='--')
    ax.set_title('plan time (one core)')
    x = np.arange(len(rows))
    ax2.bar(x - 0.2, [r['planner']['feasible_fraction'] for _, _, r in rows], 0.4,
            label='planner', color='tab:blue', alpha=0.7)
    ax2.bar(x + 0.2, [r['cross_entropy']['feasible_fraction'] for _, _, r in rows], 0.4,
            label='naive cross-entropy', color='tab:orange', alpha=0.7)
    ax2.set_xticks(x, [f'{t}\n{n}' for t, n, _ in rows], fontsize=7, rotation=45)
    ax2.set_ylim(0, 1.05)
    ax2.set_ylabel('feasible fraction')
    ax2.legend(fontsize=8)
    ax2.set_title('goals with a feasible plan')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == '__main__':
    sys.exit(main())
