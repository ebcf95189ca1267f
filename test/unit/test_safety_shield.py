"""The command guard (origami_ros/guard/): shield margin, corrector, limits, off switch.

Independent expectations: the shield's choice is re-solved with the forward model and checked
with the collision module's second, independent distance method
(``segment_rectangle_distance_by_edges``); the corrector runs against a *true* arm whose
stiffness differs from the nominal design it is given (the controller's situation).
"""
from __future__ import annotations

import numpy as np
import pytest
from design_helpers import reachable_by_commands

from origami_ros.control.policy_controller import PolicyController
from origami_ros.design.library import load_library
from origami_ros.design.tendon_paths import simulate_paths, waypoint_path
from origami_ros.envs.collision import (
    arm_segments,
    obstacle_arrays,
    segment_rectangle_distance_by_edges,
)
from origami_ros.envs.randomisation import perturbed_arm_model
from origami_ros.envs.tasks import build_observation, load_task
from origami_ros.guard.command_guard import CommandGuard, guard_for_task
from origami_ros.guard.corrector import measured_equilibrium, measured_tensions
from origami_ros.guard.settings import (
    CORRECTOR,
    HELD,
    POLICY,
    SHRUNK,
    CorrectorSettings,
    ShieldSettings,
    load_guard_settings,
)
from origami_ros.model import Equilibrium, ForwardModel
from origami_ros.model.sensitivity import tip_jacobian, tip_jacobian_fd
from origami_ros.model.solver import SLACK, STALL, TAUT

STEP = 5.0
D_MAX = 170.0


@pytest.fixture(scope='module')
def model():
    return ForwardModel(n_modules=5)


def independent_distance(plate_poses, obstacles) -> np.ndarray:
    """Smallest segment-obstacle distance (B,), by the edge method (not the shield's)."""
    p0, p1 = arm_segments(plate_poses)
    obs = obstacle_arrays(obstacles)
    d = segment_rectangle_distance_by_edges(p0[..., None, :], p1[..., None, :], obs)
    return d.min(axis=(-2, -1))


def near_wall_states(model, spec, n_entries: int = 6):
    """Designs and commands of library entries whose straight paths end close to the wall."""
    lib = load_library(spec.name, 5)
    eq = model.solve_batch(lib.displacement, lib.stiffness)
    dist = independent_distance(eq.plate_poses, spec.obstacles)
    order = np.argsort(dist)[:n_entries]
    return lib.stiffness[order], lib.displacement[order]


def test_shield_keeps_the_margin_on_random_commands_near_the_wall(model):
    spec = load_task('one_obstacle')
    margin = 1.0
    S, D = near_wall_states(model, spec)
    rng = np.random.default_rng(3)
    # states near the wall: the library entries and points a few mm back along their paths
    starts = np.concatenate([D, np.clip(D - 4.0, 0, D_MAX), np.clip(D * 0.96, 0, D_MAX)])
    S = np.concatenate([S, S, S])
    reps = 12
    d_cur = np.repeat(starts, reps, axis=0)
    Sb = np.repeat(S, reps, axis=0)
    prop = np.clip(d_cur + rng.uniform(-STEP, STEP, d_cur.shape), 0.0, D_MAX)
    eq_cur = model.solve_batch(d_cur, Sb)
    guard = CommandGuard(spec.obstacles, 5, shield=ShieldSettings(margin_mm=margin),
                         step_limit_mm=STEP, d_max_mm=D_MAX)
    out = guard.filter(d_cur, prop, eq_cur.chords, eq_cur.tip_position, Sb,
                       np.zeros((len(d_cur), 3)))
    # the independent check: solve what was let through from the current state
    now = independent_distance(eq_cur.plate_poses, spec.obstacles)
    after = independent_distance(model.solve_batch(out, Sb, start=eq_cur).plate_poses,
                                 spec.obstacles)
    need = np.minimum(model.params.clearance + margin, now)
    assert np.all(after >= need - 1e-6), (after - need).min()
    # the test means something: unguarded, many of these commands break the margin, and the
    # shield changed exactly such commands
    raw = independent_distance(model.solve_batch(prop, Sb, start=eq_cur).plate_poses,
                               spec.obstacles)
    unsafe = raw < need - 1e-6
    assert unsafe.sum() >= 10
    changed = np.any(np.abs(out - prop) > 1e-12, axis=1)
    assert np.all(changed[unsafe])
    assert np.all(np.isin(guard.last['mode'][changed], (SHRUNK, HELD)))
    # what it lets through is a part of the proposed step, tendon by tendon
    lo, hi = np.minimum(d_cur, prop), np.maximum(d_cur, prop)
    assert np.all((out >= lo - 1e-12) & (out <= hi + 1e-12))


def test_shield_lets_safe_commands_through_unchanged(model):
    spec = load_task('one_obstacle')
    d_cur = np.array([[10.0, 0.0, 0.0], [0.0, 20.0, 5.0]])
    S = np.full((2, 15), 1.5)
    eq = model.solve_batch(d_cur, S)
    assert np.all(independent_distance(eq.plate_poses, spec.obstacles) > 5.0)
    prop = d_cur + np.array([[5.0, 5.0, 0.0], [-5.0, 2.0, 5.0]]).clip(-d_cur)
    guard = CommandGuard(spec.obstacles, 5, shield=ShieldSettings(), step_limit_mm=STEP)
    out = guard.filter(d_cur, prop, eq.chords, eq.tip_position, S, np.zeros((2, 3)))
    np.testing.assert_array_equal(out, prop)


def test_shield_holds_when_the_measured_state_is_not_trusted(model):
    spec = load_task('one_obstacle')
    d_cur = np.array([[30.0, 10.0, 0.0]])
    S = np.full((1, 15), 1.0)
    eq = model.solve_batch(d_cur, S)
    guard = CommandGuard(spec.obstacles, 5, shield=ShieldSettings(fk_tolerance_mm=1.0))
    out = guard.filter(d_cur, d_cur + 3.0, eq.chords, eq.tip_position + [5.0, 0, 0], S,
                       np.zeros((1, 3)))
    np.testing.assert_array_equal(out, d_cur)


def _taut_case(model, rng):
    """A nominal design, a true arm 10-15 % off it, and a goal the true arm reaches taut."""
    while True:
        S = rng.uniform(0.5, 1.2, 15)
        S_true = S * (1.0 + rng.choice([-1.0, 1.0], 15) * rng.uniform(0.10, 0.15, 15))
        D_goal = rng.uniform([20, 5, 0], [60, 30, 15])
        rng.shuffle(D_goal)
        eq_goal = model.solve(D_goal, S_true)
        if np.all(eq_goal.mode == TAUT) and eq_goal.converged:
            return S, S_true, D_goal, eq_goal.tip_position


def test_corrector_reduces_the_tip_error_on_a_perturbed_arm(model):
    rng = np.random.default_rng(7)
    spec = load_task('reach')
    for _ in range(3):
        S, S_true, D_goal, goal = _taut_case(model, rng)
        d = np.clip(D_goal + rng.uniform(-6.0, 6.0, 3), 0.0, D_MAX)
        true = model.solve(d, S_true)                      # the arm the controller measures
        err0 = np.linalg.norm(true.tip_position - goal)
        guard = guard_for_task(spec, None, CorrectorSettings(radius_mm=50.0, deadband_mm=0.05))
        errs = [err0]
        for _ in range(25):
            cmd = guard.filter(d[None], d[None], true.chords[None], true.tip_position[None],
                               S[None], goal[None])[0]
            assert np.all(np.abs(cmd - d) <= STEP + 1e-9)
            assert np.all((cmd >= 0.0) & (cmd <= D_MAX))
            d = cmd
            true = model.solve(d, S_true, start=true)
            errs.append(np.linalg.norm(true.tip_position - goal))
        # the nominal model alone would miss: its tip at the goal's command is off by mm
        nominal_miss = np.linalg.norm(model.solve(D_goal, S).tip_position - goal)
        assert nominal_miss > 0.5
        assert err0 > 1.0
        assert errs[-1] < min(0.3, err0 / 5), (err0, errs[-5:])


def test_guard_limits_hold_at_the_range_ends(model):
    rng = np.random.default_rng(11)
    spec = load_task('one_obstacle')
    guard = guard_for_task(spec, ShieldSettings(), CorrectorSettings(radius_mm=40.0))
    B = 24
    d_cur = np.where(rng.random((B, 3)) < 0.5, rng.uniform(0, 3, (B, 3)),
                     rng.uniform(D_MAX - 3, D_MAX, (B, 3)))
    S = rng.uniform(0.4, 2.5, (B, 15))
    eq = model.solve_batch(d_cur, S)
    goal = eq.tip_position + rng.uniform(-30, 30, (B, 3))
    prop = np.clip(d_cur + rng.uniform(-STEP, STEP, (B, 3)), 0, D_MAX)
    out = guard.filter(d_cur, prop, eq.chords, eq.tip_position, S, goal)
    assert np.all(np.abs(out - d_cur) <= STEP + 1e-9)
    assert np.all((out >= 0.0) & (out <= D_MAX))


def test_guard_switched_off_passes_the_policy_through(model):
    spec = load_task('one_obstacle')
    off = guard_for_task(spec, None, None)
    assert not off.active
    d_cur = np.array([[50.0, 60.0, 0.0]])
    S = np.full((1, 15), 1.0)
    eq = model.solve_batch(d_cur, S)
    prop = d_cur + [[5.0, -5.0, 5.0]]
    np.testing.assert_array_equal(off.filter(d_cur, prop, eq.chords, eq.tip_position, S,
                                             eq.tip_position), prop)
    sh, co = load_guard_settings({'shield': {'enabled': False}, 'corrector': {'enabled': False}})
    assert sh is None and co is None
    sh, co = load_guard_settings()
    assert sh is not None and sh.margin_mm >= 0.0 and co is not None


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match='margin_mm'):
        ShieldSettings(margin_mm=-1.0)
    with pytest.raises(ValueError, match='gain'):
        CorrectorSettings(gain=0.0)
    with pytest.raises(ValueError, match='unknown keys'):
        load_guard_settings({'shield': {'margin': 1.0}})
    with pytest.raises(ValueError, match='not finite'):
        CommandGuard((), 5, corrector=CorrectorSettings()).filter(
            np.zeros((1, 3)), np.full((1, 3), np.nan), np.full((1, 5, 3), 40.0),
            np.zeros((1, 3)), np.ones((1, 15)), np.zeros((1, 3)))


def test_policy_controller_sends_the_guards_command(model):
    """The node's controller with the guard on sends the guard's commands.

    A scripted policy that stops short of the goal (at ``D_goal + off``) is corrected onto it,
    every command within the step limit; with the guard off it stays short.
    """
    S = np.full(15, 1.0)
    d_goal = np.array([30.0, 12.0, 0.0])
    goal = model.solve(d_goal, S).tip_position
    d_short = d_goal + [-4.0, 3.0, 2.0]
    spec = load_task('reach')

    def policy(obs):
        return np.clip((d_short - obs[:3]) / STEP, -1.0, 1.0)

    def run(guard):
        c = PolicyController(act=policy, build_obs=build_observation,
                             n_modules=5, goal_mm=goal, b_ini=model.params.b_ini, max_steps=30,
                             guard=guard)
        eq = model.solve(np.zeros(3), S)
        prev = np.zeros(3)
        for k in range(200):
            t = 0.01 * k
            c.set_applied(eq.command, t)
            c.set_joint_states(eq.vsj_angles, t)
            c.set_stiffness(S, t)
            c.set_tip(eq.tip_position, t)
            d = c.tick(t, ready=True)
            if d.kind == 'command':
                assert np.all(np.abs(d.command_mm - prev) <= STEP + 1e-9)
                prev = d.command_mm
                eq = model.solve(d.command_mm, S, start=eq)
            if c.done:
                break
        return np.linalg.norm(eq.tip_position - goal), c

    g = guard_for_task(spec, ShieldSettings(), CorrectorSettings())
    dist_on, c_on = run(g.filter_one)
    dist_off, _ = run(None)
    assert c_on.done_reason == 'max_steps'
    assert 1.0 < dist_off < CorrectorSettings().radius_mm     # the policy alone stops short
    assert dist_on < 0.3


# --------------------------------------------------------------------- corrector internals
def _random_equilibria(model, rng, n: int):
    """Equilibria along random straight paths, some with stalled tendons (soft designs)."""
    S = rng.uniform(0.4, 2.5, (n, 15))
    D = rng.uniform(0.0, 160.0, (n, 3))
    eq = None
    for f in np.linspace(0.0, 1.0, 33)[1:]:
        eq = model.solve_batch(f * D, S, start=eq)
    return S, D, eq


def test_measured_tensions_match_the_solvers_multipliers(model):
    """Statics of measured chords give the solver's tendon tensions.

    The tensions are the solve's KKT multipliers: taut ones below the force limit, stalled ones at
    it, slack ones zero.
    """
    rng = np.random.default_rng(3)
    S, D, eq = _random_equilibria(model, rng, 24)
    Fl = model.params.force_limit
    seen = set()
    for i in range(len(S)):
        if not eq.converged[i]:
            continue
        T = measured_tensions(model, eq.chords[i], eq.psi[i], S[i])
        for k in range(3):
            if np.isnan(T[k]):          # no free chord on this face: nothing to read
                continue
            seen.add(int(eq.mode[i, k]))
            assert T[k] == pytest.approx(eq.tendon_tension[i, k], abs=2e-3 * Fl)
            if eq.mode[i, k] == STALL:
                assert T[k] == pytest.approx(Fl, rel=2e-2)
    assert {TAUT, STALL} <= seen      # both kinds were checked


def test_measured_equilibrium_reads_the_tendon_modes(model):
    """Modes read from measured chords and statics are the solver's modes.

    Stalled and slack tendons are recognised where their command and shortening differ by only 0.3
    mm, less than the kinematic tolerance (1 mm); taut ones stay taut.
    """
    rng = np.random.default_rng(4)
    b_ini = model.params.b_ini
    seen = {TAUT: 0, STALL: 0, SLACK: 0}
    for _ in range(40):
        S = rng.uniform(0.4, 2.5, 15)
        D = rng.uniform(20.0, 160.0, 3)
        D[rng.integers(3)] = 0.0                   # one tendon left: often slack
        eq = None
        for f in np.linspace(0.0, 1.0, 33)[1:]:
            eq = model.solve(f * D, S, start=eq)
        # move every stalled / slack command to 0.3 mm of what its face does
        fs = eq.face_shortening
        D2 = np.where(eq.mode == STALL, fs + 0.3,
                      np.where((eq.mode == SLACK) & (fs > 0.3), fs - 0.3, D))
        e = model.solve(D2, S, start=eq)
        if not e.converged:
            continue
        ratio = measured_tensions(model, e.chords, e.psi, S) / model.params.force_limit
        m = measured_equilibrium(e, e.chords, D2, b_ini, 1.0, ratio, 0.9)
        for k in range(3):
            gap = abs(D2[k] - e.face_shortening[k])
            if np.isnan(ratio[k]) or (e.mode[k] != TAUT and not 0.2 < gap < 0.4):
                continue                            # no free chord to read, or not moved
            assert m.mode[k] == e.mode[k], (k, e.mode, m.mode, D2 - e.face_shortening)
            seen[int(e.mode[k])] += 1
            if e.mode[k] == STALL:
                assert m.tendon_displacement[k] == pytest.approx(e.face_shortening[k])
    assert min(seen.values()) >= 2, seen
    kin = measured_equilibrium(eq, eq.chords, D, b_ini, 1.0)   # kinematics alone
    assert kin.mode.shape == (3,)


def test_jacobian_at_the_measured_arm_is_the_true_arms(model):
    """The corrector's Jacobian at the measured chords is the true arm's.

    On arms 10 % off their design it is close to the true arm's (finite differences of warm-started
    solves of the true arm), and much closer than the nominal equilibrium's (the older
    corrector's).
    """
    rng = np.random.default_rng(5)
    b_ini = model.params.b_ini
    errs_measured, errs_nominal = [], []
    while len(errs_measured) < 4:
        S, S_true, D_goal, _ = _taut_case(model, rng)
        true = model.solve(D_goal, S_true)
        J_true = tip_jacobian_fd(model, Equilibrium.stack([true]))[0][:, -3:]
        nom = model.solve(D_goal, S)
        ratio = measured_tensions(model, true.chords, nom.psi, S) / model.params.force_limit
        J_m = tip_jacobian(model, measured_equilibrium(nom, true.chords, D_goal, b_ini, 1.0,
                                                       ratio, 0.9))[:, -3:]
        J_n = tip_jacobian(model, nom)[:, -3:]
        scale = np.linalg.norm(J_true)
        errs_measured.append(np.linalg.norm(J_m - J_true) / scale)
        errs_nominal.append(np.linalg.norm(J_n - J_true) / scale)
    assert max(errs_measured) < 0.05, errs_measured
    assert np.mean(errs_measured) < 0.5 * np.mean(errs_nominal), (errs_measured, errs_nominal)


def _scripted_guard(**over):
    """A reach guard (no obstacles) whose corrector sees tips the test makes up."""
    return guard_for_task(load_task('reach'), None,
                          CorrectorSettings(radius_mm=20.0, deadband_mm=0.05, **over))


def test_corrector_undoes_a_step_that_made_the_error_worse(model):
    """Trust region on the measured error: a step that made it worse is undone.

    A corrector step after which the measured tip is further from the goal is undone (the command
    goes back to the best one), and the next step is at most half as long; with the trust region
    off it is not.
    """
    S = np.full(15, 1.0)
    d0 = np.array([40.0, 20.0, 10.0])
    eq = model.solve(d0, S)
    goal = eq.tip_position + np.array([6.0, -4.0, 3.0])
    for trust in (True, False):
        g = _scripted_guard(trust_region=trust)
        d1 = g.filter_one(d0, d0, eq.chords, eq.tip_position, S, goal)
        step1 = np.abs(d1 - d0).max()
        assert step1 > 0.5 and g.last['mode'][0] == CORRECTOR
        worse = eq.tip_position - np.array([6.0, -4.0, 3.0])      # measured: twice as far
        d2 = g.filter_one(d1, d1, eq.chords, worse, S, goal)
        if trust:
            np.testing.assert_allclose(d2, d0)                     # back to the best command
            d3 = g.filter_one(d2, d2, eq.chords, eq.tip_position, S, goal)
            assert np.abs(d3 - d2).max() <= 0.5 * step1 + 1e-9
        else:
            assert np.abs(d2 - d0).max() > 0.0 and not np.allclose(d2, d0)


def test_corrector_keeps_the_arm_until_the_release_distance(model):
    """Hysteresis, and a new approach for a new goal.

    Engaged inside radius_mm, the corrector keeps the arm out to release_factor * radius_mm,
    and a new goal starts a new approach (the policy's step).
    """
    S = np.full(15, 1.0)
    d0 = np.array([40.0, 20.0, 10.0])
    eq = model.solve(d0, S)
    g = _scripted_guard(release_factor=2.0, trust_region=False)
    goal = eq.tip_position + np.array([10.0, 0.0, 0.0])           # 10 mm: inside 20
    prop = d0 + np.array([1.0, 1.0, 1.0])
    d1 = g.filter_one(d0, prop, eq.chords, eq.tip_position, S, goal)
    assert g.last['mode'][0] == CORRECTOR
    eq1 = model.solve(d1, S, start=eq)
    far = goal - np.array([30.0, 0.0, 0.0])                        # 30 mm: beyond 20, inside 40
    d2 = g.filter_one(d1, d1 + 1.0, eq1.chords, far, S, goal)
    assert g.last['mode'][0] == CORRECTOR
    fresh = _scripted_guard(release_factor=1.0, trust_region=False)
    e1 = fresh.filter_one(d0, prop, eq.chords, eq.tip_position, S, goal)
    fresh.filter_one(e1, e1 + 1.0, eq1.chords, far, S, goal)
    assert fresh.last['mode'][0] == POLICY                         # no hysteresis: released
    # a new goal 30 mm away: a new approach, not engaged (the policy's step goes through)
    eq2 = model.solve(d2, S, start=eq1)
    out = g.filter_one(d2, d2 + 1.0, eq2.chords, eq2.tip_position, S,
                       eq2.tip_position + np.array([0.0, 30.0, 0.0]))
    assert g.last['mode'][0] == POLICY
    np.testing.assert_allclose(out, d2 + 1.0)


def test_new_corrector_settings_are_checked():
    with pytest.raises(ValueError, match='jacobian'):
        CorrectorSettings(jacobian='exact')
    with pytest.raises(ValueError, match='release_factor'):
        CorrectorSettings(release_factor=0.5)
    with pytest.raises(ValueError, match='min_step_mm'):
        CorrectorSettings(min_step_mm=0.0)
    with pytest.raises(ValueError, match='stall_ratio'):
        CorrectorSettings(stall_ratio=1.5)


def test_a_step_through_a_stalled_tendons_excess_is_not_undone(model):
    """A step through a stalled tendon's excess command is not undone.

    A released stalled tendon moves the tip only once its command is back at what it achieves:
    that step is not judged by the trust region (it would look like a failure and be undone for
    ever, as it was for the co-optimised checkpoints under force-limit error).
    """
    rng = np.random.default_rng(12)
    for _ in range(50):
        S = rng.uniform(0.4, 1.0, 15)
        d0 = np.array([rng.uniform(120.0, 170.0), rng.uniform(0.0, 40.0), 0.0])
        eq = model.solve(d0, S)
        k = 0
        excess = d0[k] - eq.face_shortening[k]
        if eq.mode[k] == STALL and excess > 6.0:
            break
    else:
        pytest.fail('no stalled arm found')
    # a goal the arm reaches by releasing tendon k below what it achieves
    d_goal = eq.command.copy()
    d_goal[k] = eq.face_shortening[k] - 3.0
    goal = model.solve(d_goal, S).tip_position
    g = guard_for_task(load_task('reach'), None, CorrectorSettings(radius_mm=40.0))
    d1 = g.filter_one(d0, d0, eq.chords, eq.tip_position, S, goal)
    assert d1[k] < d0[k] - 1.0                       # releasing
    e1 = model.solve(d1, S, start=eq)                # still in the excess: (almost) nothing
    assert np.linalg.norm(e1.tip_position - eq.tip_position) < 0.1       # moved
    # measured as not closer (nothing moved): a judged step would now be undone
    d2 = g.filter_one(d1, d1, e1.chords, eq.tip_position, S, goal)
    assert d2[k] < d1[k] - 1.0, (d0, d1, d2)          # goes on releasing, no undo to d0




def test_corrector_reaches_the_bounded_optimum_with_a_tendon_at_zero():
    """The corrector ends at the bounded optimum with tendon 3 held at D = 0.

    A held-out one_obstacle goal on a +-10 % arm: tendon 3 at D = 0 and an error
    only its going below zero would remove. Clipping the full damped-least-squares step at the
    bound left the other tendons' share of it, which did not reduce the error; the trust region
    shrank and the arm was held 3.7 mm from the goal. The step is now solved without a tendon
    that would leave [0, d_max] (an active set), and the arm ends at the bounded least-squares
    optimum of the true arm (slow reference, scipy), 1.1 mm. The inputs are the arm's nominal
    design, its drawn true stiffness, the goal and the command when the corrector took over.
    """
    model = ForwardModel(n_modules=5)
    phys = perturbed_arm_model(model)
    S = np.array([1.775141, 0.421397, 0.562226, 0.614097, 2.209175, 1.127708, 0.411911, 0.4,
                  0.79604, 0.427227, 0.733791, 1.306539, 0.505397, 2.043831, 0.4])
    S_true = np.array([1.686739, 0.44719, 0.582069, 0.640759, 2.266446, 1.234064, 0.398127,
                       0.391862, 0.748741, 0.388837, 0.691658, 1.415103, 0.539781, 1.885395,
                       0.408302])
    goal = np.array([-61.923702, 15.377987, 57.192458])
    d = np.array([86.9777, 58.5983, 0.0])
    eq, _, _ = simulate_paths(phys, S_true[None], waypoint_path(d)[None])
    true = eq[0]
    err0 = np.linalg.norm(true.tip_position - goal)
    guard = guard_for_task(load_task('reach'), None, CorrectorSettings())
    for _ in range(40):
        d = guard.filter_one(d, d, true.chords, true.tip_position, S, goal)
        assert 0.0 <= d.min() and d.max() <= D_MAX
        true = phys.solve(d, S_true, start=true)
    err = np.linalg.norm(true.tip_position - goal)
    # slow reference: the command in [0, d_max]^3 closest to the goal (scipy, numeric)
    best = reachable_by_commands(phys, S_true, goal, d, diff_step=1e-4, ftol=1e-8,
                                 max_nfev=None)
    assert err0 > 3.0 and best < 3.0
    assert d[2] == 0.0
    assert err < best + 0.1, (err0, err, best, d)
