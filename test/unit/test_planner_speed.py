"""The planner's speed-ups compute what they replace (issue 25).

- ``simulate_paths`` follows the rows on the solver's state: the same equilibria, clearances
  and convergence as the public API row by row (``solve_batch`` from the previous row's
  equilibrium, every row collision-checked), bit for bit.
- ``scenario_scores(..., top=k)`` stops scoring the designs that ``k`` others surely outrank:
  its ``k`` best-ranked designs, their order and their scores (so the robust verdict, score
  >= ``scenario_good``) are those of the full scoring, on seeded cases of every task.
- A refine's ``refined`` solves are those of simulating its returned designs and commands.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from origami_ros.design import load_library
from origami_ros.design.scenarios import scenario_scores
from origami_ros.design.search import GoalSearch
from origami_ros.design.settings import SETTINGS
from origami_ros.design.tendon_paths import pad_paths, simulate_paths, waypoint_path
from origami_ros.envs.collision import min_clearance
from origami_ros.envs.randomisation import perturbed_arm_model
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel


@pytest.fixture(scope='module')
def fm():
    return ForwardModel(5)


def row_by_row(model, S, paths, obstacles):
    """The reference: ``solve_batch`` row after row, collision-checked at every row.

    Only the arms whose command changed are solved, each from its previous row's equilibrium
    (a repeated command keeps its equilibrium).
    """
    B, K = paths.shape[:2]
    eq = model.solve_batch(paths[:, 0], S)
    conv = eq.converged.copy()
    mc = min_clearance(eq.plate_poses, obstacles) if obstacles else np.full(B, np.inf)
    for i in range(1, K):
        idx = np.nonzero(np.any(paths[:, i] != paths[:, i - 1], axis=1))[0]
        if idx.size:
            sub = model.solve_batch(paths[idx, i], S[idx], start=eq[idx])
            conv[idx] &= sub.converged
            for f in dataclasses.fields(sub):
                getattr(eq, f.name)[idx] = getattr(sub, f.name)
        if obstacles:
            mc = np.minimum(mc, min_clearance(eq.plate_poses, obstacles))
    return eq, mc, conv


def library_cases(task, n, seed, spread_S=0.2, spread_D=10.0):
    lib = load_library(task, 5)
    rng = np.random.default_rng(seed)
    i = rng.integers(len(lib), size=n)
    S = np.clip(lib.stiffness[i] + spread_S * rng.standard_normal((n, 15)), 0.4, 2.5)
    D = np.clip(lib.displacement[i] + spread_D * rng.standard_normal((n, 3)), 0.0, 170.0)
    return S, D


@pytest.mark.parametrize('task, wide', [('two_obstacles', False), ('one_obstacle', True)])
def test_simulate_paths_equals_row_by_row_solves(fm, task, wide):
    model = perturbed_arm_model(fm) if wide else fm
    spec = load_task(task)
    S, D = library_cases(task, 4, seed=3)
    D[1] = D[0] * 0.3                      # paths of very different lengths (padded rows)
    paths = pad_paths([waypoint_path(d) for d in D])
    ref = row_by_row(model, S, paths, spec.obstacles)
    got = simulate_paths(model, S, paths, spec.obstacles)
    for f in dataclasses.fields(ref[0]):
        np.testing.assert_array_equal(getattr(got[0], f.name), getattr(ref[0], f.name),
                                      err_msg=f.name)
    np.testing.assert_array_equal(got[1], ref[1])
    np.testing.assert_array_equal(got[2], ref[2])
    assert np.isfinite(got[1]).all() and (got[1] < 1e3).all()   # the walls were checked


def test_simulate_paths_refuses_a_row_out_of_range(fm):
    paths = np.zeros((1, 3, 3))
    paths[0, 2] = [0.0, 0.0, 1e4]
    with pytest.raises(ValueError, match='D must lie in'):
        simulate_paths(fm, np.full((1, 15), 1.0), paths)


@pytest.mark.parametrize('task, seed', [('reach', 0), ('one_obstacle', 1), ('two_obstacles', 2)])
def test_early_stopped_scores_rank_and_rate_as_the_full_scoring(fm, task, seed):
    spec = load_task(task)
    lib = load_library(task, 5)
    rng = np.random.default_rng(seed)
    goal = lib.tip[rng.integers(len(lib))] + rng.normal(0.0, 1.0, 3)
    idx = lib.nearest(goal, 5)             # five nearby designs: scores spread over [0, 1]
    S, D = lib.stiffness[idx], lib.displacement[idx]
    key = np.linalg.norm(lib.tip[idx] - goal, axis=1)
    full = scenario_scores(fm, S, D, goal, spec, seed, n=6)
    assert np.all((full >= 0.0) & (full <= 1.0))
    for top in (1, 3):
        part = scenario_scores(fm, S, D, goal, spec, seed, n=6, top=top, key=key)
        want = np.lexsort((key, -full))[:top]
        got = np.lexsort((key, -part))[:top]
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(part[got], full[want])
        assert (part[got[0]] >= SETTINGS.scenario_good) == (full.max() >= SETTINGS.scenario_good)
        if top == 1:                       # the early stop did stop something here
            assert np.isnan(part).any()
        # a design left unscored is one that top others outrank in the full scoring
        for c in np.nonzero(np.isnan(part))[0]:
            assert np.sum((full > full[c]) | ((full == full[c]) & (key < key[c]))) >= top


def test_refined_solves_are_those_of_its_result(fm):
    spec = load_task('one_obstacle')
    S0, D0 = library_cases('one_obstacle', 4, seed=5, spread_S=0.1, spread_D=5.0)
    goal = load_library('one_obstacle', 5).tip[0]
    ws = GoalSearch(goal, spec, fm, deadline=float('inf'), min_clearance_mm=0.5)
    S, D, _ = ws.refine(S0, D0, 'library', max_iter=4)
    eq, mc, conv = ws.refined
    ref = simulate_paths(fm, S, pad_paths([waypoint_path(d) for d in D]), spec.obstacles)
    np.testing.assert_array_equal(eq.tip_position, ref[0].tip_position)
    np.testing.assert_array_equal(eq.tendon_displacement, ref[0].tendon_displacement)
    np.testing.assert_array_equal(mc, ref[1])
    np.testing.assert_array_equal(conv, ref[2])
