"""Held-out evaluation of an any-goal checkpoint: planner, closed loop and open loop.

    python -m origami_ros.design.evaluate --task one_obstacle --goals 200 --seed 2
        [--checkpoint DIR] [--out out/any_goal_eval/one_obstacle.json] [--plot FILE]
        [--guard-set shield.margin_mm=0.5 ...]

Draws ``--goals`` uniform goals from the task's ``goal_region`` with ``--seed`` (the training
library used seed 1), plans each, and on the planner-feasible ones runs (a) the checkpoint's
deterministic policy in closed loop and (b) the plan's ``tendon_path`` open loop, both in the
training environment's dynamics on the exact model, and both again on randomised arms (the
model errors of ``randomisation`` in ``config/training.yaml``, enabled or not there: the arm
differs from the design the policy and the plan assume). The closed loop runs twice on the same
arms: the policy alone (``closed_loop*``) and the policy with the command guard
(``guarded*``: shield and terminal corrector of :mod:`origami_ros.guard`, settings of
``config/safety_shield.yaml``, what ``policy_node`` deploys). Reports the planner's feasible
count and, for each, success rate, median and 95th-percentile final distance and collisions.
Writes JSON (atomic) and optionally a histogram of the final distances (PNG).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import matplotlib
import numpy as np
import yaml

from origami_ros.coopt.checkpoint import load_policy
from origami_ros.envs.randomisation import Randomisation
from origami_ros.envs.tasks import load_task
from origami_ros.files import save_figure
from origami_ros.guard.command_guard import guard_for_task
from origami_ros.guard.settings import load_guard_settings
from origami_ros.locate import default_checkpoint, load_config

from .goal_library import plan_goals
from .rollout import run_open_loop, run_policy


def _stats(r: dict) -> dict:
    d = r['final_distance_mm']
    return {'success': int(r['success'].sum()), 'n': len(d),
            'success_rate': float(r['success'].mean()) if len(d) else float('nan'),
            'median_final_distance_mm': float(np.median(d)) if len(d) else float('nan'),
            'p95_final_distance_mm': float(np.percentile(d, 95)) if len(d) else float('nan'),
            'collisions': int(r['collided'].sum())}


def evaluate(task: str, checkpoint: str | Path, n_goals: int, seed: int,
             time_limit_s: float = 10.0, guard_overrides: dict | None = None) -> tuple[dict, dict]:
    """Run the evaluation (module docstring); returns (summary, raw per-goal arrays).

    Args:
        task: task name.
        checkpoint: any-goal checkpoint directory.
        n_goals: held-out goals drawn from the region.
        seed: goal / planner / randomisation seed.
        time_limit_s: planner time limit per goal, s.
        guard_overrides: over ``config/safety_shield.yaml`` (``{'shield': {...}, ...}``).
    """
    spec = load_task(task)
    shield, corrector = load_guard_settings(guard_overrides)
    policy = load_policy(checkpoint, n_modules=spec.n_modules)
    goals = spec.goal_region.sample(np.random.default_rng(seed), n_goals)
    t0 = time.perf_counter()
    plans = plan_goals(task, goals, spec.n_modules, seed=seed, time_limit_s=time_limit_s)
    plan_wall = time.perf_counter() - t0
    ok = [p for p in plans if p.feasible]
    summary = {'task': task, 'checkpoint': str(checkpoint), 'goals': n_goals, 'seed': seed,
               'planner_feasible': len(ok),
               'plan_s_median': float(np.median([p.solve_s for p in plans])),
               'plan_wall_s': plan_wall, 'load_avg': os.getloadavg()}
    raw = {'goals': goals, 'feasible': np.array([p.feasible for p in plans])}
    if ok:
        closed = run_policy(policy, ok, spec)
        open_ = run_open_loop(ok, spec)
        guarded = run_policy(policy, ok, spec, guard=guard_for_task(spec, shield, corrector))
        summary['closed_loop'] = _stats(closed)
        summary['guarded'] = _stats(guarded)
        summary['guard'] = guard_for_task(spec, shield, corrector).settings()
        summary['open_loop'] = _stats(open_)
        rnd = Randomisation.from_config({**(load_config('training').get('randomisation') or {}),
                                         'enabled': True})
        if rnd is not None:
            summary['randomisation'] = rnd.as_dict()
            cr = run_policy(policy, ok, spec, rnd, seed)
            gr = run_policy(policy, ok, spec, rnd, seed, guard=guard_for_task(spec, shield,
                                                                             corrector))
            orr = run_open_loop(ok, spec, rnd, seed)
            summary['closed_loop_randomised'] = _stats(cr)
            summary['guarded_randomised'] = _stats(gr)
            summary['open_loop_randomised'] = _stats(orr)
            raw['randomised'] = {'closed_final_distance_mm': cr['final_distance_mm'],
                                 'guarded_final_distance_mm': gr['final_distance_mm'],
                                 'open_final_distance_mm': orr['final_distance_mm']}
        raw['closed_final_distance_mm'] = closed['final_distance_mm']
        raw['guarded_final_distance_mm'] = guarded['final_distance_mm']
        raw['open_final_distance_mm'] = open_['final_distance_mm']
    return summary, raw


def plot_distances(raw: dict, path: str | Path, title: str) -> None:
    """Histograms of final distances: policy, policy + guard, open loop (PNG, atomic).

    Left the exact model, right the randomised arms (when evaluated).
    """
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415 - lazy: after choosing the Agg backend
    panels = [('exact model', raw)] + ([('randomised arm', raw['randomised'])]
                                       if 'randomised' in raw else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 3.5), squeeze=False)
    bins = np.logspace(-2, 2.5, 40)
    for ax, (name, data) in zip(axes[0], panels):
        for k, lab in (('closed_final_distance_mm', 'policy (closed loop)'),
                       ('guarded_final_distance_mm', 'policy + guard (closed loop)'),
                       ('open_final_distance_mm', 'plan tendon_path (open loop)')):
            if k in data:
                ax.hist(np.maximum(data[k], 1e-2), bins=bins, alpha=0.5, label=lab)
        ax.axvline(3.0, color='k', lw=1, ls='--', label='3 mm success')
        ax.set_xscale('log')
        ax.set_xlabel('final distance to goal (mm)')
        ax.set_ylabel('goals')
        ax.set_title(f'{title}, {name}', fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def parse_guard_set(items: list[str]) -> dict:
    """``['shield.margin_mm=1.0', ...]`` -> ``{'shield': {'margin_mm': 1.0}}`` (YAML values).

    Raises:
        ValueError: an item that is not ``shield.KEY=VALUE`` or ``corrector.KEY=VALUE``.
    """
    over: dict = {}
    for item in items:
        key, sep, val = item.partition('=')
        sec, dot, name = key.partition('.')
        if not sep or not dot or sec not in ('shield', 'corrector') or not name:
            raise ValueError(f'--guard-set {item!r}: expected shield.KEY=VALUE or '
                             'corrector.KEY=VALUE')
        over.setdefault(sec, {})[name] = yaml.safe_load(val)
    return over


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--task', required=True)
    ap.add_argument('--goals', type=int, default=200)
    ap.add_argument('--seed', type=int, default=2)
    ap.add_argument('--checkpoint', default=None)
    ap.add_argument('--out', default=None)
    ap.add_argument('--plot', default=None)
    ap.add_argument('--guard-set', action='append', default=[], metavar='SECTION.KEY=VALUE',
                    help='override config/safety_shield.yaml (ablations), e.g. '
                         'shield.margin_mm=1.0 or corrector.enabled=false; repeatable')
    a = ap.parse_args(argv)
    ck = a.checkpoint or default_checkpoint(a.task, 'any_goal')
    try:
        over = parse_guard_set(a.guard_set)
    except ValueError as e:
        ap.error(str(e))
    summary, raw = evaluate(a.task, ck, a.goals, a.seed, guard_overrides=over)
    out = Path(a.out or f'out/any_goal_eval/{a.task}.json')
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + '.tmp')
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(out)
    if a.plot:
        plot_distances(raw, a.plot,
                       f'{a.task}: {summary["planner_feasible"]} planner-feasible goals')
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
