"""Robust inverse design: plans that stay reachable when the arm is not the design.

A robust plan reaches its goal with every tendon taut below 80 % of the force limit and a path
1 mm clear of the walls beyond the collision clearance. What that buys is checked
independently of the planner's own machinery: the plan is replayed one ``solve`` per row, and
on arms whose stiffness is drawn 10 % off the design a generic least-squares solve over the
tendon commands alone (scipy, finite differences, every evaluation a fresh solve from the
straight arm) must still bring the tip to the goal, where the plain plan of the same goals on
the same arms often cannot (its tendons stall, so its goal lies on the force-limited sheet).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from design_helpers import reachable_by_commands, replay

from origami_ros.design import load_library, plan_reach, waypoint_path
from origami_ros.design.planner import scenario_scores
from origami_ros.envs.collision import in_collision
from origami_ros.envs.randomisation import TRUE_STIFFNESS_RANGE
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel
from origami_ros.model.solver import STALL

N_ARMS = 6
REL = 0.10
ROBUST = {'force_margin': 0.2, 'clearance_margin_mm': 1.0}
PLAIN = {'force_margin': 0.0, 'clearance_margin_mm': 0.0}


@pytest.fixture(scope='module')
def fm():
    return ForwardModel(5)


@pytest.fixture(scope='module')
def wide(fm):
    """The physics of a perturbed arm (stiffness may leave the design range)."""
    lo, hi = TRUE_STIFFNESS_RANGE
    return ForwardModel(5, params=replace(fm.params, s_min=lo, s_max=hi))


def region_goals(task: str, n: int, seed: int) -> np.ndarray:
    return load_task(task).goal_region.sample(np.random.default_rng(seed), n)


@pytest.fixture(scope='module')
def one_obstacle_plans(fm):
    goals = region_goals('one_obstacle', 6, seed=21)
    robust = [plan_reach(g, 'one_obstacle', seed=i, time_limit_s=20.0, model=fm, **ROBUST)
              for i, g in enumerate(goals)]
    plain = [plan_reach(g, 'one_obstacle', seed=i, time_limit_s=20.0, model=fm, **PLAIN)
             for i, g in enumerate(goals)]
    return goals, robust, plain


def test_robust_plans_are_taut_below_the_margin_and_clear(fm, one_obstacle_plans):
    goals, robust, _ = one_obstacle_plans
    spec = load_task('one_obstacle')
    done = [p for p in robust if p.feasible and p.stats['robust']]
    assert len(done) >= 4, [(p.feasible, p.stats) for p in robust]
    for p in done:
        eq, margin = replay(fm, p.stiffness, p.tendon_path, spec.obstacles)
        assert np.linalg.norm(eq.tip_position - p.goal_mm) < spec.success_mm
        assert margin > 1.0                       # 1 mm beyond the collision clearance
        assert not np.any(eq.mode == STALL)       # every tendon still has force to spare
        assert eq.tendon_tension.max() <= 0.8 * fm.params.force_limit * (1 + 1e-6)
        assert p.stats['force_margin'] >= 0.2 - 1e-6


def test_robust_plans_stay_reachable_on_perturbed_arms(fm, wide, one_obstacle_plans):
    goals, robust, plain = one_obstacle_plans
    rng = np.random.default_rng(5)
    reached = {'robust': 0, 'plain': 0}      # within 1 mm
    near = {'robust': 0, 'plain': 0}         # within the 3 mm success radius
    tried = 0
    for r, q in zip(robust, plain):
        if not (r.feasible and r.stats['robust'] and q.feasible):
            continue
        for _ in range(N_ARMS):
            f = 1.0 + rng.uniform(-REL, REL, 15)
            tried += 1
            for name, p in (('robust', r), ('plain', q)):
                dist = reachable_by_commands(wide, p.stiffness * f, p.goal_mm,
                                             p.tendon_path[-1])
                reached[name] += dist < 1.0
                near[name] += dist < 3.0
    assert tried >= 4 * N_ARMS
    # the robustness bar at +-10 % (>= 90 % success) holds for the commands alone on a robust
    # plan's design; the plain plans of the same goals lose many of the same arms
    assert near['robust'] >= 0.9 * tried, (near, tried)
    assert reached['robust'] >= 0.8 * tried, (reached, tried)
    assert reached['plain'] < reached['robust'] and near['plain'] < near['robust'], (reached, near)


def test_robust_plan_is_reproducible(fm):
    g = region_goals('two_obstacles', 1, seed=8)[0]
    a = plan_reach(g, 'two_obstacles', seed=3, time_limit_s=30.0, model=fm, **ROBUST)
    b = plan_reach(g, 'two_obstacles', seed=3, time_limit_s=30.0, model=fm, **ROBUST)
    assert a.feasible == b.feasible and a.stats['robust'] == b.stats['robust']
    np.testing.assert_array_equal(a.stiffness, b.stiffness)
    np.testing.assert_array_equal(a.tendon_path, b.tendon_path)


@pytest.mark.parametrize('task', ['reach', 'one_obstacle', 'two_obstacles'])
def test_robust_library_entries_keep_the_force_margin(fm, task):
    lib = load_library(task, 5, robust=True)
    assert lib is not None and len(lib) > 500
    spec = load_task(task)
    idx = np.random.default_rng(0).choice(len(lib), 12, replace=False)
    ok = 0
    for i in idx:
        eq, margin = replay(fm, lib.stiffness[i], waypoint_path(lib.displacement[i]),
                            spec.obstacles)
        ok += (not np.any(eq.mode == STALL)
               and eq.tendon_tension.max() <= 0.8 * fm.params.force_limit * (1 + 1e-6)
               and margin > 0.0)
    assert ok >= 10


@pytest.mark.parametrize('kw', [{'force_margin': 1.0}, {'force_margin': -0.1},
                                {'clearance_margin_mm': -1.0},
                                {'force_margin': float('nan')}])
def test_bad_margins_are_refused(kw):
    with pytest.raises(ValueError, match='margin'):
        plan_reach([-50.0, 0.0, 50.0], 'one_obstacle', **kw)


def test_scenario_scores_bounds(fm):
    """Scenario scores: 1 without error, 0 out of reach, the same for the same seed.

    A plan's own design and command score 1 without error and 0 for a goal out of reach.
    """
    spec = load_task('one_obstacle')
    g = region_goals('one_obstacle', 1, seed=31)[0]
    p = plan_reach(g, 'one_obstacle', seed=0, time_limit_s=20.0, model=fm, **ROBUST)
    assert p.feasible and p.final_distance_mm < 2.0
    exact = scenario_scores(fm, p.stiffness[None], p.tendon_path[-1][None], p.goal_mm, spec,
                            seed=0, rel=0.0, abs_=0.0)
    assert exact[0] == 1.0
    far = scenario_scores(fm, p.stiffness[None], p.tendon_path[-1][None],
                          p.goal_mm + [0.0, 0.0, 500.0], spec, seed=0)
    assert far[0] == 0.0
    a = scenario_scores(fm, p.stiffness[None], p.tendon_path[-1][None], p.goal_mm, spec, seed=4)
    b = scenario_scores(fm, p.stiffness[None], p.tendon_path[-1][None], p.goal_mm, spec, seed=4)
    np.testing.assert_array_equal(a, b)


def reached_on_perturbed_arms(wide, plans: dict, n_arms: int, obstacles=None) -> dict:
    """On how many of ``n_arms`` seeded arms the commands alone reach each plan's goal.

    The arms are 10 % / 0.05 off each plan's design (the same draws for every plan); an arm
    counts when the tip gets within 3 mm, and with ``obstacles`` only if the arm there is also
    clear of them (the collision test of the envs).
    """
    rng = np.random.default_rng(17)
    near = dict.fromkeys(plans, 0)
    for _ in range(n_arms):
        f = 1.0 + rng.uniform(-REL, REL, 15)
        a = rng.uniform(-0.05, 0.05, 15)
        for name, p in plans.items():
            S = np.clip(p.stiffness * f + a, *TRUE_STIFFNESS_RANGE)
            dist, d = reachable_by_commands(wide, S, p.goal_mm, p.tendon_path[-1],
                                            return_command=True)
            free = obstacles is None or not in_collision(
                wide.solve(d, S).plate_poses[None], obstacles,
                clearance=wide.params.clearance)[0]
            near[name] += bool(dist < 3.0 and free)
    return near


def test_scenario_choice_picks_a_design_that_stays_reachable(fm, wide):
    """The scenario choice gives a design the commands still reach on perturbed arms.

    Held-out goal 25 of ``one_obstacle`` (seed 2), where the first converged robust
    candidate is fragile: on arms 10 % / 0.05 off the design (not the planner's draws), the
    commands alone (scipy least squares, fresh solves) reach the scenario-chosen plan's goal
    within 3 mm on at least 75 % of them, and on clearly more of them than the first converged
    candidate's.
    """
    g = load_task('one_obstacle').goal_region.sample(np.random.default_rng(2), 32)[25]
    chosen = plan_reach(g, 'one_obstacle', seed=2, time_limit_s=20.0, model=fm,
                        design_search_s=0.0, **ROBUST)          # the choice alone
    first = plan_reach(g, 'one_obstacle', seed=2, time_limit_s=20.0, model=fm, scenarios=0,
                       **ROBUST)
    assert chosen.feasible and first.feasible and chosen.stats['robust']
    assert first.stats['scenario_score'] is None and chosen.stats['scenario_score'] >= 0.5
    n_arms = 16
    near = reached_on_perturbed_arms(wide, {'chosen': chosen, 'first': first}, n_arms)
    # (one run: 13 of 16 against 8 of 16)
    assert near['chosen'] >= 0.75 * n_arms and near['chosen'] >= near['first'] + 3, near


def test_design_search_finds_a_design_that_stays_reachable(fm, wide):
    """The design search replaces a fragile plan by one the commands still reach.

    Held-out goal 11 of ``two_obstacles`` (seed 2): the stages before the design search end
    with a design that scored 0.12 (0.00 on 32 other arms). On arms 10 % / 0.05 off the design
    (not the planner's draws), the commands alone (scipy least squares, fresh solves) reach the
    design search's plan within 3 mm on at least 75 % of them, and on clearly more of them than
    the plan without it.
    """
    g = load_task('two_obstacles').goal_region.sample(np.random.default_rng(2), 64)[11]
    # a budget well beyond the few seconds the search needs: it stops at a perfect score,
    # and its seeded CMA-ES then gives the same design whatever the machine's load (with the
    # default 6 s a loaded machine cut it short: 5 of 12 arms in one clean-clone run)
    searched = plan_reach(g, 'two_obstacles', seed=13, time_limit_s=60.0, model=fm,
                          design_search_s=40.0)
    before = plan_reach(g, 'two_obstacles', seed=13, time_limit_s=20.0, model=fm,
                        design_search_s=0.0)
    assert searched.feasible and before.feasible
    assert before.stats['scenario_score'] < 0.75 and 'design-search' not in before.stats['stages']
    assert searched.method == 'design-search'
    assert searched.stats['scenario_score'] > before.stats['scenario_score']
    assert searched.min_clearance_mm > before.min_clearance_mm - 1e-9 or \
        searched.min_clearance_mm > 0.5
    n_arms = 12
    near = reached_on_perturbed_arms(wide, {'searched': searched, 'before': before}, n_arms,
                                     obstacles=load_task('two_obstacles').obstacles)
    # (one run: 11 of 12 against 3 of 12)
    assert near['searched'] >= 0.75 * n_arms and near['searched'] >= near['before'] + 4, near


@pytest.mark.parametrize('bad', [-1.0, np.nan])
def test_bad_design_search_time_is_refused(bad):
    with pytest.raises(ValueError, match='design_search_s'):
        plan_reach([-50.0, 0.0, 50.0], 'reach', design_search_s=bad)
