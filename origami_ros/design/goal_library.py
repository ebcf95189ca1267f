"""Training goals for the any-goal controller: plans for seeded goals of a task's region.

    python -m origami_ros.design.goal_library --task one_obstacle --goals 400 --seed 1 --out FILE

Draws ``--goals`` uniform goals from the task's ``goal_region`` (seeded), plans each with
:func:`origami_ros.design.plan_reach` and keeps the feasible ones as a
:class:`~origami_ros.envs.goals.GoalLibrary` (goal, planned design, plan hint). Goals the
planner cannot reach are left out: the controller is only ever asked to drive to a goal the
planner found feasible.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
from tqdm import tqdm

from origami_ros.envs.goals import GoalLibrary
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel

from .planner import plan_reach
from .rollout import plans_library


def plan_goals(task: str, goals: np.ndarray, n_modules: int = 5, seed: int = 0,
               time_limit_s: float = 3.0, progress: bool = True) -> list:
    """Plans for ``goals`` (G, 3) mm, in order (one shared model)."""
    spec = load_task(task, n_modules=n_modules)
    model = ForwardModel(n_modules=n_modules)
    return [plan_reach(g, spec, seed=seed + i, time_limit_s=time_limit_s, model=model)
            for i, g in enumerate(tqdm(goals, desc=f'plans {task}', disable=not progress))]


def build_goal_library(task: str, n_goals: int, seed: int, n_modules: int = 5,
                       time_limit_s: float = 3.0, progress: bool = True
                       ) -> tuple[GoalLibrary, dict]:
    """Plan ``n_goals`` seeded goals; the feasible ones as a library, plus summary statistics."""
    spec = load_task(task, n_modules=n_modules)
    goals = spec.goal_region.sample(np.random.default_rng(seed), n_goals)
    plans = plan_goals(task, goals, n_modules, seed, time_limit_s, progress)
    ok = [p for p in plans if p.feasible]
    lib = plans_library(ok, task)
    stats = {'task': task, 'seed': seed, 'goals': n_goals, 'feasible': len(ok),
             'median_plan_s': float(np.median([p.solve_s for p in plans]))}
    return lib, stats


def main(argv: list[str] | None = None) -> int:
    """Command line (see the module docstring)."""
    ap = argparse.ArgumentParser(description='Plan seeded training goals for the any-goal policy.')
    ap.add_argument('--task', required=True)
    ap.add_argument('--goals', type=int, default=400)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--n-modules', type=int, default=5)
    ap.add_argument('--time-limit', type=float, default=3.0)
    ap.add_argument('--out', required=True)
    a = ap.parse_args(argv)
    t0 = time.time()
    lib, stats = build_goal_library(a.task, a.goals, a.seed, a.n_modules, a.time_limit)
    lib.save(a.out)
    stats['wall_s'] = round(time.time() - t0, 1)
    print(json.dumps(stats))
    return 0


if __name__ == '__main__':
    sys.exit(main())
