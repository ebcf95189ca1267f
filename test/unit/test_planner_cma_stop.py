"""The global CMA-ES fallback stops once it has converged (``cma_tolx``, issue 25).

- A goal the global start (the middle of the range) cannot plan: CMA-ES converges far from it
  and ends by itself, long before a deadline it is given, with no plan. (Started at the
  library's closest candidate, ``cma_local_mm``, it is planned: test_planner_cma_local.py.)
- A reachable goal with no library (so only CMA-ES can find it): still planned, and the stop
  does not change the search before it fires (the same design and command as without it).
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from origami_ros.design import load_library, plan_reach
from origami_ros.design.library import DesignLibrary
from origami_ros.design.search import GoalSearch
from origami_ros.design.settings import SETTINGS
from origami_ros.design.tendon_paths import waypoint_path
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel


@pytest.fixture(scope='module')
def fm():
    return ForwardModel(5)


def test_shipped_stop_is_on():
    assert SETTINGS.cma_tolx > 0.0


def test_blocked_goal_ends_by_convergence_not_the_deadline(fm):
    """A goal the global start cannot plan stops by convergence, not at the deadline.

    ``bench_design_ab``'s ``two_obstacles`` region goal 7: the library starts come within
    ~3.6 mm, CMA-ES from scratch converges near 10 mm and, left alone, creeps on for minutes
    (measured: 6,135 generations, 5 CPU min, to ``cma``'s own ``tolstagnation``, ending at
    8.8 mm). With the stop it ends by itself long before a far deadline, and the closest tip
    it reports is the library's.
    """
    spec = load_task('two_obstacles')
    goal = spec.goal_region.sample(np.random.default_rng(100), 12)[7]
    s = GoalSearch(goal, spec, fm, time.perf_counter() + 600.0, 0.5)
    lib = load_library('two_obstacles', 5)
    idx = lib.nearest(goal, 16)
    s.evaluate(lib.stiffness[idx], [waypoint_path(d) for d in lib.displacement[idx]], 'library')
    assert s.best is None and s.closest is not None
    before = s.closest[0]
    s.cma(7, tolx=SETTINGS.cma_tolx, patience=SETTINGS.cma_patience)
    assert s.best is None
    assert s.time_left() > 0.0                  # it stopped itself, the deadline is far away
    assert s.closest[0] == before               # CMA-ES found nothing closer


def test_reachable_goal_without_a_library_is_still_planned(fm):
    lib = load_library('one_obstacle', 5)
    empty = DesignLibrary(lib.stiffness[:0], lib.displacement[:0], lib.tip[:0], 'one_obstacle')
    goal = np.array([-50.0, 0.0, 50.0])
    plan = plan_reach(goal, 'one_obstacle', seed=0, time_limit_s=60.0, model=fm, library=empty,
                      robust_library=empty, force_margin=0.0, clearance_margin_mm=0.0,
                      scenarios=0)
    assert plan.feasible and plan.method == 'cma'
    assert np.linalg.norm(plan.final_tip - goal) < 3.0
    # the stop only ends a converged search: before it fires, the search is the same
    spec = load_task('one_obstacle')
    a = GoalSearch(goal, spec, fm, time.perf_counter() + 600.0, 0.5)
    b = GoalSearch(goal, spec, fm, time.perf_counter() + 600.0, 0.5)
    ra, rb = a.cma(0, tolx=SETTINGS.cma_tolx), b.cma(0, tolx=0.0)
    np.testing.assert_array_equal(ra[0], rb[0])
    np.testing.assert_array_equal(ra[1], rb[1])
    assert a.n_sims == b.n_sims
