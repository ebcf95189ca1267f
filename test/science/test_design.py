"""Inverse design: the planner on known goals, and the implicit tip Jacobian.

plan_reach on known reachable and unreachable goals; the implicit tip Jacobian against finite
differences.
"""
from __future__ import annotations

import numpy as np
import pytest
from design_helpers import replay

from origami_ros.design import check_path, load_library, plan_reach, simulate_paths, waypoint_path
from origami_ros.design.planner import PLAIN_CLEARANCE_MM, SCENARIO_GOOD, ReachPlan
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel
from origami_ros.model.sensitivity import tip_jacobian, tip_jacobian_fd


@pytest.fixture(scope='module')
def fm():
    return ForwardModel(5)


def known_reachable(fm, task, n, seed):
    """Tips of collision-free forward solves of random (S, D) near shipped library entries.

    Each tip is reachable by construction (straight path from D = 0, no collision).
    """
    spec = load_task(task)
    lib = load_library(task, 5)
    rng = np.random.default_rng(seed)
    goals = []
    while len(goals) < n:
        i = rng.integers(len(lib), size=16)
        S = np.clip(lib.stiffness[i] + 0.2 * rng.standard_normal((16, 15)), 0.4, 2.5)
        D = np.clip(lib.displacement[i] + 10.0 * rng.standard_normal((16, 3)), 0.0, 170.0)
        K = int(np.ceil(170 / 5)) + 1
        paths = np.stack([np.concatenate([waypoint_path(d), np.repeat(d[None], K, 0)])[:K]
                          for d in D])
        eq, mc, conv = simulate_paths(fm, S, paths, spec.obstacles)
        tip = eq.tip_position
        inside = np.all((tip >= spec.goal_region.lo) & (tip <= spec.goal_region.hi), axis=1)
        goals += list(tip[conv & (mc > 0) & inside])
    return np.array(goals[:n])


@pytest.mark.parametrize('task', ['reach', 'one_obstacle', 'two_obstacles'])
def test_known_reachable_goals_are_planned(fm, task):
    spec = load_task(task)
    goals = known_reachable(fm, task, 8, seed=11)
    plans = [plan_reach(g, task, seed=0, time_limit_s=5.0, model=fm) for g in goals]
    assert sum(p.feasible for p in plans) >= 7, [round(p.final_distance_mm, 2) for p in plans]
    for g, p in zip(goals, plans):
        if not p.feasible:
            continue
        check_path(p.tendon_path)
        assert p.stiffness.min() >= 0.4 and p.stiffness.max() <= 2.5
        eq, margin = replay(fm, p.stiffness, p.tendon_path, spec.obstacles)
        tip = eq.tip_position
        assert np.linalg.norm(tip - g) < 3.0
        np.testing.assert_allclose(tip, p.final_tip, atol=1e-6)
        assert margin > 0.0
        if spec.obstacles:
            # the guard's shield margin (plain stages; the continuation keeps 0.999 of it)
            assert margin > 0.999 * PLAIN_CLEARANCE_MM
            assert abs(margin - p.min_clearance_mm) < 1e-6


# Each goal lies farther than the straight arm's length (189 mm) from module 1's base (z = 3.5),
# so no plan can reach it whatever the search's budget. (A former third goal, [0, 0, -40] under
# the base, is not: with a 60 s limit the CMA-ES fallback plans it to 2.7 mm.)
@pytest.mark.parametrize('goal', [[0.0, 0.0, 260.0], [-300.0, 0.0, 50.0], [0.0, 0.0, -200.0]])
def test_unreachable_goal_is_infeasible_with_closest_tip(fm, goal):
    assert np.linalg.norm(np.asarray(goal) - [0.0, 0.0, 3.5]) > 189.0 + 5.0
    plan = plan_reach(goal, 'one_obstacle', time_limit_s=1.0, model=fm)
    assert not plan.feasible
    assert np.all(np.isfinite(plan.closest_tip))
    # every tip lies within the straight arm's length (189 mm) of module 1's base (z = 3.5):
    # the reported distance can be no smaller than the goal's distance to that ball
    lower = np.linalg.norm(np.asarray(goal) - [0.0, 0.0, 3.5]) - 189.0
    assert plan.final_distance_mm >= lower - 1e-6
    assert plan.final_distance_mm == pytest.approx(np.linalg.norm(plan.closest_tip - goal))


@pytest.mark.parametrize('bad', [[1.0, 2.0], [np.nan, 0.0, 50.0], 'x', [np.inf, 0, 0]])
def test_bad_goal_is_refused(bad):
    with pytest.raises(ValueError, match='goal'):
        plan_reach(bad, 'reach')


@pytest.mark.parametrize('bad', [-0.1, np.nan, np.inf])
def test_bad_plain_clearance_is_refused(bad):
    with pytest.raises(ValueError, match='plain_clearance_mm'):
        plan_reach([-50.0, 0.0, 50.0], 'reach', plain_clearance_mm=bad)


def test_unknown_task_is_refused():
    with pytest.raises(ValueError, match='unknown task'):
        plan_reach([-50.0, 0.0, 50.0], 'nope')


def test_implicit_jacobian_matches_finite_differences(fm):
    """Against central differences of warm-started solves.

    Where the active set changes within the difference step (a kink: forward and backward
    differences disagree) the implicit derivative must equal one of the one-sided ones.
    """
    rng = np.random.default_rng(4)
    S = rng.uniform(0.4, 2.5, (12, 15))
    D = rng.uniform(0.0, 170.0, (12, 3))
    eq = fm.solve_batch(D, S)
    J_c = tip_jacobian_fd(fm, eq)
    smooth_checked = 0
    for i in range(12):
        J = tip_jacobian(fm, eq[i])
        scale = np.abs(J_c[i]).max()
        bad = np.abs(J - J_c[i]) > 1e-5 * scale
        for col in np.where(bad.any(axis=0))[0]:
            one_sided = []
            for sgn in (+1.0, -1.0):
                z = np.concatenate([S[i], D[i]])
                h = 1e-6 if col < 15 else 1e-5
                z[col] += sgn * h
                e2 = fm.solve(z[15:], z[:15], start=eq[i])
                one_sided.append(sgn * (e2.tip_position - eq.tip_position[i]) / h)
            assert np.abs(one_sided[0] - one_sided[1]).max() > 1e-3 * scale   # a real kink
            assert min(np.abs(J[:, col] - o).max() for o in one_sided) < 1e-3 * scale
        smooth_checked += int((~bad).all())
    assert smooth_checked >= 8


def test_jacobian_physics_stall_and_rigid(fm):
    """Stalled tendon, straight chords and rigid joints move nothing.

    A stalled tendon's displacement and a straight chord's stiffness have no effect; with all
    joints rigid the tip does not move at all.
    """
    rng = np.random.default_rng(5)
    S = rng.uniform(0.4, 1.0, 15)
    eq = fm.solve(np.array([170.0, 0.0, 0.0]), S)
    J = tip_jacobian(fm, eq)
    assert eq.tendon_tension[0] == pytest.approx(fm.params.force_limit)   # stalled at 170 mm
    np.testing.assert_allclose(J[:, 15], 0.0, atol=1e-9)
    straight = np.isclose(eq.chords.reshape(-1), fm.params.b_ini)
    assert straight.any()
    np.testing.assert_allclose(J[:, :15][:, straight], 0.0, atol=1e-9)
    rigid = fm.solve(np.array([30.0, 10.0, 0.0]), np.full(15, 2.5))
    np.testing.assert_allclose(tip_jacobian(fm, rigid), 0.0, atol=1e-9)


def test_plain_plans_keep_at_least_the_shipped_shield_margin():
    """A plan closer to a wall than the shield allows is one the guarded loop cannot follow."""
    from origami_ros.guard.settings import load_guard_settings  # noqa: PLC0415
    shield, _ = load_guard_settings()
    assert shield is not None and PLAIN_CLEARANCE_MM >= shield.margin_mm


def test_rated_robust_needs_a_feasible_plan_with_a_good_score():
    """ReachPlan.rated_robust: feasible and scenario score >= SCENARIO_GOOD, else False."""
    z = np.zeros(3)

    def plan(feasible, **stats):
        return ReachPlan(goal_mm=z, task='reach', stiffness=np.ones(15),
                         tendon_path=np.zeros((1, 3)), final_tip=z, final_distance_mm=0.0,
                         min_clearance_mm=np.inf, feasible=feasible, closest_tip=z,
                         solve_s=0.0, stats=stats)
    assert plan(True, scenario_score=SCENARIO_GOOD).rated_robust
    assert not plan(True, scenario_score=SCENARIO_GOOD - 0.01).rated_robust
    assert not plan(True, scenario_score=None).rated_robust
    assert not plan(True).rated_robust
    assert not plan(False, scenario_score=1.0).rated_robust
