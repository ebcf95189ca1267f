"""Thermoplastic stiffness curve, inverse, heater lag and setpoint clamp (pure, no ROS)."""
import numpy as np
import pytest

from origami_ros.sim.thermal import (
    ThermalParams,
    ThermalState,
    clamp_setpoints,
    heater_response,
    heater_step,
    stiffness_from_temperature,
    temperature_for_stiffness,
)

P = ThermalParams.from_config()


def test_config_matches_spec():
    assert P.ambient == 25.0 and P.t_glass == 60.0 and P.t_soft == 75.0
    assert (P.s_rigid, P.s_soft) == (2.5, 0.4)
    assert P.tau == 5.0 and (P.setpoint_min, P.setpoint_max) == (20.0, 90.0)


def test_endpoints_and_plateaus():
    assert stiffness_from_temperature(25.0, P) == pytest.approx(2.5, abs=1e-12)
    assert stiffness_from_temperature(75.0, P) == pytest.approx(0.4, abs=1e-12)
    np.testing.assert_allclose(stiffness_from_temperature([0, 10, 20, 25], P), 2.5)
    np.testing.assert_allclose(stiffness_from_temperature([75, 80, 90, 200], P), 0.4)
    # glass transition: half-way at 60 C, steepest descent near it
    assert stiffness_from_temperature(60.0, P) == pytest.approx(1.45, abs=1e-12)
    T = np.linspace(25, 75, 50001)
    slope = np.gradient(stiffness_from_temperature(T, P), T)
    assert 57.0 < T[np.argmin(slope)] < 66.0


def test_strictly_monotonic_and_smooth():
    T = np.linspace(25.0, 75.0, 20001)
    s = stiffness_from_temperature(T, P)
    assert np.all(np.diff(s) <= 0)
    # strictly decreasing inside (the glassy plateau is so flat that within ~0.5 C of 25 C the
    # change is below double precision at 2.5, so test strictness away from the very ends)
    Ti = np.linspace(25.5, 74.5, 20001)
    assert np.all(np.diff(stiffness_from_temperature(Ti, P)) < 0)
    assert np.all((s >= 0.4) & (s <= 2.5))
    # C1: the slope is continuous and goes to 0 at both plateaus (no kink)
    slope = np.diff(s) / np.diff(T)
    assert abs(slope[0]) < 1e-3 and abs(slope[-1]) < 5e-3
    assert np.max(np.abs(np.diff(slope))) < 1e-3


def test_inverse_round_trip():
    S = np.linspace(0.4, 2.5, 1001)
    T = temperature_for_stiffness(S, P)
    np.testing.assert_allclose(stiffness_from_temperature(T, P), S, atol=1e-9)
    assert T[0] == pytest.approx(75.0) and T[-1] == pytest.approx(25.0)
    T2 = np.linspace(25, 75, 501)
    np.testing.assert_allclose(temperature_for_stiffness(stiffness_from_temperature(T2, P), P),
                               T2, atol=1e-5)
    # vectorised, keeps the shape
    assert temperature_for_stiffness(np.full((5, 3), 1.0), P).shape == (5, 3)


@pytest.mark.parametrize('bad', [0.39, 2.51, -1.0, float('nan'), float('inf')])
def test_inverse_refuses_outside_range(bad):
    with pytest.raises(ValueError, match=r'\[0.4, 2.5\]'):
        temperature_for_stiffness([1.0, bad], P)


def test_lag_matches_analytic_exponential():
    tau, dt = 5.0, 0.02
    T = np.array([25.0, 25.0, 90.0])
    T_set = np.array([75.0, 20.0, 25.0])
    T0 = T.copy()
    for k in range(1, 1001):
        T = heater_step(T, T_set, dt, tau)
        if k in (1, 50, 250, 1000):
            np.testing.assert_allclose(T, heater_response(T0, T_set, k * dt, tau), rtol=1e-12)
    # one time constant: 63.2 % of the step
    T1 = heater_response(25.0, 75.0, tau, tau)
    assert T1 == pytest.approx(25 + 50 * (1 - np.exp(-1)))
    # exact discretisation: independent of the step size
    a = heater_step(heater_step(30.0, 70.0, 0.5, tau), 70.0, 0.5, tau)
    np.testing.assert_allclose(a, heater_step(30.0, 70.0, 1.0, tau), rtol=1e-14)
    with pytest.raises(ValueError):
        heater_step(T, T_set, 0.1, 0.0)


def test_clamping():
    out, mask = clamp_setpoints([10.0, 25.0, 60.0, 95.0, 1e9, -1e9], 20.0, 90.0)
    np.testing.assert_array_equal(out, [20.0, 25.0, 60.0, 90.0, 90.0, 20.0])
    np.testing.assert_array_equal(mask, [True, False, False, True, True, True])
    with pytest.raises(ValueError):
        clamp_setpoints([float('nan')])


def test_state_and_params():
    st = ThermalState(6, P)
    np.testing.assert_allclose(st.stiffness, 2.5)
    mask = st.set_setpoints([75, 75, 75, 25, 25, 200])
    assert mask.tolist() == [False] * 5 + [True]
    for _ in range(2000):
        st.step(0.05)
    np.testing.assert_allclose(st.stiffness[:3], 0.4, atol=1e-6)
    st.reset()
    np.testing.assert_allclose(st.temperature, 25.0)
    st2 = ThermalState(3, P, initial_stiffness=[0.4, 1.0, 2.5])
    np.testing.assert_allclose(st2.stiffness, [0.4, 1.0, 2.5], atol=1e-9)
    with pytest.raises(ValueError, match='unknown'):
        ThermalParams.from_config({'thermal': {'taux': 1.0}})
    with pytest.raises(ValueError):
        ThermalParams(t_glass=80.0)
    assert ThermalParams.from_config(tau=0.5).tau == 0.5
