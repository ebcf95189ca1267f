"""Calibration (issue 21): derivatives, the arm file in the simulator, plans, and the fit.

The fit runs on synthetic recordings of random arms (noise 0.5 mm tip, 0.5 degC, 2 % tension).

The expectations are independent of the fit: the true arm the recording was drawn from, finite
differences of the forward model, the thermal module's curve, the simulator's own state.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from origami_ros.calibration.arm_file import ArmFile, SensorNoise, load_arm
from origami_ros.calibration.arms import draw_arm
from origami_ros.calibration.data import Recording
from origami_ros.calibration.fit import UnidentifiableError, fit_arm, plan_identifiability
from origami_ros.calibration.mcap_io import RecordingError, read_recording_dir
from origami_ros.calibration.model import (
    ArmParams,
    curve_derivatives,
    predict,
    temperature_history,
)
from origami_ros.calibration.plan import MAX_PLAN_S, Plan, load_plan, make_plan
from origami_ros.calibration.synthetic import simulate_recording
from origami_ros.model import ForwardModel
from origami_ros.model.sensitivity import equilibrium_jacobian
from origami_ros.recording import EpisodeWriter
from origami_ros.sim.simulator import Simulator
from origami_ros.sim.thermal import ThermalParams, heater_step, stiffness_from_temperature

NOISE = SensorNoise(tip_noise_mm=0.5, temperature_noise_c=0.5, tension_noise_rel=0.02)


@pytest.fixture(scope='module')
def nominal() -> ArmFile:
    return load_arm()


@pytest.fixture(scope='module')
def plan(nominal) -> Plan:
    # 10 mm steps: half the windows of the default plan (5 mm, the motors' step limit), so the
    # fit test costs half; the synthetic arm has no step limit. The default plan is benchmarked
    # (benchmarks/bench_calibration.py).
    return make_plan(nominal, step_mm=10.0)


def _fd_sensors(fm, eq, S, D, h=1e-5):
    """Central differences of tip, tension, displacement in (S, D, kappa, F_l), warm-started."""
    p = fm.params
    base = np.concatenate([S, D, [p.kappa, p.force_limit]])

    def f(x):
        m = ForwardModel(fm.n, params=replace(p, kappa=x[-2], force_limit=x[-1]))
        e = m.solve(x[len(S):len(S) + 3], x[:len(S)], start=eq)
        return np.concatenate([e.tip_position, e.tendon_tension, e.tendon_displacement])

    out = np.zeros((9, base.size))
    for i in range(base.size):
        a, b = base.copy(), base.copy()
        a[i] += h
        b[i] -= h
        out[:, i] = (f(a) - f(b)) / (2 * h)
    return out


@pytest.mark.parametrize('case', ['soft', 'stalled'])
def test_equilibrium_jacobian_matches_finite_differences(case):
    fm = ForwardModel(5)
    rng = np.random.default_rng(4)
    if case == 'soft':      # two taut tendons on soft joints
        S, D = rng.uniform(0.4, 1.2, 15), np.array([22.0, 14.0, 3.0])
    else:                   # module 2 soft, the rest stiff: tendon 1 stalls at the force limit
        S = np.full(15, 2.4)
        S[3:6] = 0.9
        D = np.array([60.0, 2.0, 1.0])
    eq = fm.solve(D, S)
    assert eq.converged
    if case == 'stalled':
        assert eq.mode[0] == 1 and eq.tendon_tension[0] == pytest.approx(fm.params.force_limit)
    E = equilibrium_jacobian(fm, eq)
    ana = np.vstack([E['tip'], E['tension'], E['displacement']])
    num = _fd_sensors(fm, eq, S, D)
    scale = np.abs(num).max(axis=1, keepdims=True) + 1e-3
    assert np.abs(ana - num).max() / scale.max() < 1e-4, np.abs(ana - num).max(axis=1)
    assert np.all(np.abs(ana - num) < 1e-4 * scale + 1e-6)


def test_curve_and_temperature_derivatives():
    th = ThermalParams(t_glass=57.0, s_rigid=2.8, s_soft=0.35)
    T = np.linspace(18.0, 85.0, 135)
    s, dT, dtg, dsr, dss = curve_derivatives(T, th.t_rigid, th.t_glass, th.t_soft, th.s_rigid,
                                             th.s_soft)
    assert np.allclose(s, stiffness_from_temperature(T, th), atol=1e-12)
    h = 1e-6
    for arg, ana in ((0, dT), (2, dtg), (3, dsr), (4, dss)):
        a = [T, th.t_rigid, th.t_glass, th.t_soft, th.s_rigid, th.s_soft]
        b = list(a)
        a[{0: 0, 2: 2, 3: 4, 4: 5}[arg]] = a[{0: 0, 2: 2, 3: 4, 4: 5}[arg]] + h
        b[{0: 0, 2: 2, 3: 4, 4: 5}[arg]] = b[{0: 0, 2: 2, 3: 4, 4: 5}[arg]] - h
        num = (curve_derivatives(*a)[0] - curve_derivatives(*b)[0]) / (2 * h)
        assert np.allclose(ana, num, atol=1e-6)
    # the lag: closed form between setpoint changes equals the thermal module's exact steps
    rec = Recording('r', 1, 25.0, np.array([0.0, 3.0, 10.0]),
                    np.array([[25.0] * 3, [80.0, 60.0, 40.0], [30.0] * 3]), np.zeros(0),
                    np.zeros((0, 3)), np.array([1.0]), np.zeros(1), np.zeros(1), np.zeros((1, 3)),
                    np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3)), np.ones(1))
    times = np.array([2.0, 5.0, 9.5, 14.0])
    got, dgot = temperature_history(rec, 4.0, times)
    ref = []
    for t in times:
        x = np.full(3, 25.0)
        x = heater_step(x, np.array([80.0, 60.0, 40.0]), min(max(t - 3.0, 0), 7.0), 4.0) \
            if t > 3 else x
        if t > 10:
            x = heater_step(x, np.full(3, 30.0), t - 10.0, 4.0)
        ref.append(x)
    assert np.allclose(got, ref, atol=1e-9)
    num = (temperature_history(rec, 4.0 + 1e-6, times)[0]
           - temperature_history(rec, 4.0 - 1e-6, times)[0]) / 2e-6
    assert np.allclose(dgot, num, atol=1e-6)


def test_simulator_runs_the_arm_file(nominal):
    th = nominal.thermal_params()
    arm = replace(nominal, stiffness_scale=tuple(np.linspace(0.8, 1.2, 15)),
                  tendon_offset_mm=(1.5, -1.0, 0.0), model={'kappa': 0.6, 'force_limit': 0.17},
                  thermal={'t_glass': 58.0, 's_soft': 0.45})
    sim = Simulator(5, arm.thermal_params(), arm=arm, seed=3)
    sim.set_setpoints(np.full(15, 70.0))
    sim.step(100.0)
    curve = stiffness_from_temperature(sim.thermal.temperature, arm.thermal_params())
    assert np.allclose(sim.stiffness, curve * np.linspace(0.8, 1.2, 15))
    assert sim.model.params.kappa == 0.6 and sim.model.params.force_limit == 0.17
    sim.command(np.array([10.0, 0.0, 0.0]))
    sim.step(0.02)
    assert np.allclose(sim.eq.command, [11.5, 0.0, 0.0])        # the motor pulls D + offset
    assert np.allclose(sim.applied_command_mm, [10.0, 0.0, 0.0])  # reported in its own frame
    # the nominal arm file is the nominal simulator
    a = Simulator(5, th, arm=nominal)
    b = Simulator(5, th)
    for s in (a, b):
        s.set_setpoints(np.full(15, 66.0))
        s.step(30.0)
        s.command(np.array([0.0, 20.0, 5.0]))
        s.step(0.02)
    assert np.allclose(a.eq.tip_position, b.eq.tip_position, atol=1e-12)
    # sensors: the noise the file says, seeded; exact without
    noisy = Simulator(5, th, arm=replace(arm, sensors=NOISE), seed=11)
    reads = [noisy.sense() for _ in range(3000)]
    tip = np.array([r['tip_mm'] for r in reads])
    assert np.allclose(tip.std(axis=0), 0.5, rtol=0.08)
    assert np.allclose(tip.mean(axis=0), noisy.eq.tip_position, atol=0.05)
    temp = np.array([r['temperature_c'] for r in reads])
    assert temp.std(axis=0).mean() == pytest.approx(0.5, rel=0.05)
    again = Simulator(5, th, arm=replace(arm, sensors=NOISE), seed=11)
    assert np.array_equal(again.sense()['tip_mm'], reads[0]['tip_mm'])
    assert np.array_equal(a.sense()['tip_mm'], a.eq.tip_position)


def test_plan_limits_timing_and_round_trip(plan, nominal, tmp_path):
    th = nominal.thermal_params()
    assert plan.duration_s < MAX_PLAN_S
    assert {e.name for e in plan.episodes} >= {'cold', 'all_hot', 'module_1', 'module_5'}
    assert any(e.heldout for e in plan.episodes) and not all(e.heldout for e in plan.episodes)
    prev = np.full(15, th.ambient)
    for e in plan.episodes:
        sp = np.asarray(e.setpoints)
        assert th.setpoint_min <= sp.min() and sp.max() <= th.setpoint_max
        C = np.vstack([np.zeros((1, 3)), np.asarray(e.commands), np.zeros((1, 3))])
        assert np.abs(np.diff(C, axis=0)).max() <= plan.step_mm + 1e-9
        assert C.min() >= 0.0
        # the wait brings every joint within 0.25 degC of its new setpoint (first-order lag)
        T = heater_step(prev, sp, e.heat_s, th.tau)
        assert np.abs(T - sp).max() <= 0.25 + 1e-6
        prev = sp
    path = plan.save(tmp_path / 'plan.yaml')
    back = load_plan(path)
    assert back.to_dict() == plan.to_dict()
    bad = replace(back.episodes[1], commands=[[0.0, 0.0, 0.0], [12.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match='step'):
        Plan(**{**back.__dict__, 'episodes': [bad]})


def test_plan_identifies_every_parameter_and_needs_tensions_for_the_scale(plan, nominal):
    noise = {'tip': 0.5, 'temperature': 0.5, 'tension_rel': 0.02, 'displacement': 0.01}
    with_t = plan_identifiability(plan, nominal, noise, use_tension=True)
    assert with_t['unidentifiable'] == [] and min(with_t['singular_values']) >= 3.0
    without = plan_identifiability(plan, nominal, noise, use_tension=False)
    # exactly invariant without tensions: the shape does not see the common scale of every
    # stiffness and kappa (and of the force limit, where a pull stalls)
    null = [d for d in without['unidentifiable'] if d['singular_value'] < 1e-3]
    assert any('model.kappa' in d['direction'] and 'thermal.s_soft' in d['direction']
               for d in null), null


def _true_arm(seed: int) -> ArmFile:
    return replace(draw_arm(np.random.default_rng(seed), name=f'true-{seed}'), sensors=NOISE)


def test_fit_recovers_a_random_arm(nominal):
    plan = make_plan(nominal)       # the default plan (5 mm steps): what a lab records
    true = _true_arm(21)
    rec = simulate_recording(plan, true, seed=5)
    res = fit_arm([rec], nominal)
    ap = ArmParams(5)
    fit = dict(zip(ap.names, res.values))
    tv = dict(zip(ap.names, ap.values(true)))
    assert res.unidentifiable == []
    for k in ('model.kappa', 'model.force_limit', 'thermal.tau'):
        assert fit[k] == pytest.approx(tv[k], rel=0.05), k
    assert fit['thermal.t_glass'] == pytest.approx(tv['thermal.t_glass'], abs=1.0)
    # the gauge-free quantities: every joint's stiffness on both plateaus
    sf = np.asarray(res.arm.stiffness_scale)
    st = np.asarray(true.stiffness_scale)
    for key in ('thermal.s_rigid', 'thermal.s_soft'):
        assert np.allclose(fit[key] * sf, tv[key] * st, rtol=0.05), key
    assert np.allclose(res.arm.tendon_offset_mm, true.tendon_offset_mm, atol=0.2)
    assert res.heldout_rmse_mm <= 1.1 * res.noise_floor_mm
    # the fitted file predicts the true arm's noise-free tip on the held-out episodes (only
    # they are simulated again: the prediction follows the same setpoint history)
    held_plan = Plan(**{**plan.__dict__, 'episodes': [e for e in plan.episodes if e.heldout]})
    exact = simulate_recording(held_plan, replace(true, sensors=SensorNoise()), seed=0)
    held = exact.heldout
    assert held.sum() >= 20
    p_fit = predict(ap, ap.theta(res.arm), exact, nominal, jacobian=False)
    p_nom = predict(ap, ap.theta(nominal), exact, nominal, jacobian=False)
    rms_fit = np.sqrt(np.mean((p_fit.tip[held] - exact.tip[held]) ** 2))
    rms_nom = np.sqrt(np.mean((p_nom.tip[held] - exact.tip[held]) ** 2))
    assert rms_fit < 0.5, rms_fit
    assert rms_nom > 2.0, rms_nom


def test_fit_fails_loudly_on_data_that_cannot_identify(plan, nominal):
    true = _true_arm(22)
    short = Plan(**{**plan.__dict__, 'episodes': [e for e in plan.episodes
                                                  if e.name in ('module_1', 'heldout_64C')]})
    rec = simulate_recording(short, true, seed=1)
    with pytest.raises(UnidentifiableError, match='stiffness_scale'):
        fit_arm([rec], nominal)
    res = fit_arm([rec], nominal, allow_unidentifiable=True, max_nfev=3)
    assert res.unidentifiable and not res.summary()['ok']
    # no tensions: the common scale of stiffness, kappa and force limit is not fixed
    rec_nt = simulate_recording(plan, true, seed=1, tensions=False)
    with pytest.raises(UnidentifiableError, match='model.kappa'):
        fit_arm([rec_nt], nominal, use_tension=False)


def test_bad_input_gets_a_clear_error(nominal, plan, tmp_path):
    with pytest.raises(ValueError, match='no recordings'):
        fit_arm([], nominal)
    with pytest.raises(RecordingError, match='does not exist'):
        read_recording_dir(tmp_path / 'nothing', 5, 25.0)
    (tmp_path / 'empty').mkdir()
    with pytest.raises(RecordingError, match='no recordings'):
        read_recording_dir(tmp_path / 'empty', 5, 25.0)
    d = tmp_path / 'partial'
    d.mkdir()
    w = EpisodeWriter(d / 'a.mcap', {'/tip_pose': 'geometry_msgs/msg/PoseStamped'})
    w.write('/tip_pose', {'header': {'stamp': {'sec': 1, 'nanosec': 0}, 'frame_id': 'base_link'},
                          'pose': {'position': {'x': 0.0, 'y': 0.0, 'z': 0.19},
                                   'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}}})
    w.close()
    with pytest.raises(RecordingError, match='calibration_step'):
        read_recording_dir(d, 5, 25.0)
    four = ArmFile(name='four', n_modules=4)
    with pytest.raises(ValueError, match="arm 'four' has 4"):
        simulate_recording(plan, four)
    rec = simulate_recording(Plan(**{**plan.__dict__, 'episodes': plan.episodes[:1]}), nominal)
    with pytest.raises(ValueError, match='4 modules'):
        fit_arm([rec], four)
