"""The global CMA-ES fallback starts at the closest candidate of the earlier stages (issue 25).

``cma_local_mm`` / ``cma_local_sigma`` (``config/planner.yaml``): when the library stages came
within ``cma_local_mm`` of the goal without a plan, CMA-ES starts at their closest
collision-free candidate with a small step instead of the middle of the range. The goal below
(``bench_design_ab``'s ``two_obstacles`` region goal 7) is one the global search never plans
(``test_planner_cma_stop.py``: it converges ~10 mm away, the library's closest tip is 3.6 mm);
started at the library's closest candidate the same CMA-ES finds a plan, checked here by an
independent simulation of its path.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from origami_ros.design import load_library
from origami_ros.design.search import GoalSearch, cma_start
from origami_ros.design.settings import SETTINGS
from origami_ros.design.tendon_paths import check_path, simulate_paths, waypoint_path
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel


@pytest.fixture(scope='module')
def fm():
    return ForwardModel(5)


def _blocked(fm):
    spec = load_task('two_obstacles')
    goal = spec.goal_region.sample(np.random.default_rng(100), 12)[7]
    s = GoalSearch(goal, spec, fm, time.perf_counter() + 600.0, 0.5)
    lib = load_library('two_obstacles', 5)
    idx = lib.nearest(goal, 16)
    s.evaluate(lib.stiffness[idx], [waypoint_path(d) for d in lib.displacement[idx]], 'library')
    assert s.best is None and s.closest is not None and s.closest[0] > spec.success_mm
    return spec, goal, s


def test_start_is_the_closest_candidate_only_when_it_came_close(fm):
    _, goal, s = _blocked(fm)
    got = cma_start(s, SETTINGS)
    assert SETTINGS.cma_local_mm > s.closest[0]
    np.testing.assert_array_equal(got['start'][0], s.closest[2])
    np.testing.assert_array_equal(got['start'][1], s.closest[3][-1])
    assert got['sigma'] == SETTINGS.cma_local_sigma < 0.5
    # farther than cma_local_mm, switched off, or nothing collision-free: the global start
    assert cma_start(s, dataclasses.replace(SETTINGS, cma_local_mm=s.closest[0])) == {}
    assert cma_start(s, dataclasses.replace(SETTINGS, cma_local_mm=0.0)) == {}
    s.closest = None
    assert cma_start(s, SETTINGS) == {}


def test_local_start_plans_the_goal_the_global_search_misses(fm):
    spec, goal, s = _blocked(fm)
    n0 = s.n_sims
    s.cma(7, tolx=SETTINGS.cma_tolx, patience=SETTINGS.cma_patience, **cma_start(s, SETTINGS))
    assert s.best is not None, 'the local CMA-ES found no plan'
    assert s.n_sims - n0 <= 24 * 40                # it needed few generations, not a minute
    _, S, path, _, _, _ = s.best
    check_path(path)
    eq, mc, conv = simulate_paths(fm, S[None], path[None], spec.obstacles, fm.params.clearance)
    assert conv[0]
    assert np.linalg.norm(eq.tip_position[0] - goal) < spec.success_mm
    assert mc[0] > 0.5                             # the plain plans' margin, every row
