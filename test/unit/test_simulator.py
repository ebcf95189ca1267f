"""The simulator behind sim_node, without ROS.

Model, thermal lag, reset, collision, the cold-stall diagnosis, quaternions.
"""
from __future__ import annotations

import numpy as np
import pytest
import yaml

from origami_ros.calibration.arm_file import SensorNoise, load_arm
from origami_ros.locate import config_dir
from origami_ros.sim.simulator import Simulator, quaternion_xyzw
from origami_ros.sim.thermal import ThermalParams, heater_response

N = 5
TH = ThermalParams.from_config(tau=0.5)


@pytest.fixture(scope='module')
def sim():
    return Simulator(N, TH, task='one_obstacle')


def test_starts_straight_and_cold_with_the_tasks_obstacles(sim):
    np.testing.assert_allclose(sim.eq.tip_position, [0.0, 0.0, 37.5 * N + 1.5], atol=1e-9)
    np.testing.assert_allclose(sim.thermal.temperature, TH.ambient)
    np.testing.assert_allclose(sim.stiffness, TH.s_rigid)
    cfg = yaml.safe_load((config_dir() / 'tasks.yaml').read_text())['tasks']['one_obstacle']
    np.testing.assert_allclose(sim.obstacles, np.asarray(cfg['obstacles'], float))
    np.testing.assert_allclose(sim.goal_mm, cfg['goal'])
    with pytest.raises(ValueError, match='unknown task'):
        sim.set_task('no_such_task')


def test_cold_pull_stalls_and_says_so(sim):
    sim.command([20.0, 0.0, 0.0])
    res = sim.step(0.02)
    assert res.solved and res.ok
    assert sim.cold_stall()
    np.testing.assert_allclose(sim.eq.tip_position, [0.0, 0.0, 37.5 * N + 1.5], atol=1e-6)
    np.testing.assert_allclose(sim.applied_command_mm, [20.0, 0.0, 0.0])
    sim.command([0.0, 0.0, 0.0])
    sim.step(0.02)
    assert not sim.cold_stall()


def test_temperatures_follow_the_setpoints_with_the_lag(sim):
    sim.reset()
    T_set = np.full(3 * N, 80.0)
    assert not sim.set_setpoints(T_set).any()
    for _ in range(10):
        sim.step(0.05)
    np.testing.assert_allclose(sim.thermal.temperature,
                               heater_response(TH.ambient, 80.0, 0.5, TH.tau), rtol=1e-9)
    for _ in range(200):
        sim.step(0.05)
    np.testing.assert_allclose(sim.stiffness, TH.s_soft, atol=1e-9)
    # soft joints: the same pull now moves the tip sideways, no stall
    sim.command([20.0, 0.0, 0.0])
    assert sim.step(0.02).ok and not sim.cold_stall()
    assert np.linalg.norm(sim.eq.tip_position[:2]) > 5.0
    assert sim.step(0.0) == type(sim.step(0.0))(solved=False, ok=True)    # nothing changed
    sim.set_thermal_params(setpoint_max=60.0)
    np.testing.assert_allclose(sim.thermal.setpoint, 60.0)


def test_reset_releases_straightens_and_cools(sim):
    sim.command([40.0, 10.0, 0.0])
    sim.step(0.02)
    sim.reset()
    np.testing.assert_allclose(sim.applied_command_mm, 0.0)
    np.testing.assert_allclose(sim.eq.tip_position, [0.0, 0.0, 37.5 * N + 1.5], atol=1e-9)
    np.testing.assert_allclose(sim.thermal.temperature, TH.ambient)
    np.testing.assert_allclose(sim.thermal.setpoint, TH.ambient)
    assert not sim.collides(1.0)


def test_initial_stiffness_and_commands_clamped():
    s = Simulator(N, TH, initial_stiffness=[0.4])
    np.testing.assert_allclose(s.stiffness, 0.4, atol=1e-9)
    assert s.command([500.0, -3.0, 1.0])
    np.testing.assert_allclose(s.command_mm, [s.d_max_mm, 0.0, 1.0])
    assert not s.command([500.0, -3.0, 1.0])


@pytest.mark.parametrize('seed', range(5))
def test_quaternion_matches_the_rotation(seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x, y, z, w = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    got = quaternion_xyzw(R)
    assert got[3] >= 0 and abs(np.linalg.norm(got) - 1) < 1e-12
    np.testing.assert_allclose(got, q if w >= 0 else -q, atol=1e-12)


def test_quaternion_is_scipys_value_for_value():
    """The fast path gives scipy's canonical quaternions exactly, one matrix or a stack.

    Random rotations, the half turns about each axis (trace -1, the diagonal picks the case),
    the identity, a matrix just off orthonormal (scipy orthonormalises it: the slow path) and a
    reflection (scipy refuses it: so does this).
    """
    from scipy.spatial.transform import Rotation  # noqa: PLC0415

    Rs = Rotation.random(2000, random_state=3).as_matrix()
    special = np.stack([np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
                        np.diag([-1.0, -1.0, 1.0]),
                        Rotation.from_rotvec([0.0, 0.0, np.pi]).as_matrix(),
                        Rotation.from_rotvec([np.pi / np.sqrt(2)] * 2 + [0.0]).as_matrix()])
    for stack in (Rs, special):
        want = Rotation.from_matrix(stack).as_quat(canonical=True)
        np.testing.assert_array_equal(quaternion_xyzw(stack), want)
        for R, q in zip(stack[:50], want[:50]):
            np.testing.assert_array_equal(quaternion_xyzw(R), q)
    off = Rs[0] * (1.0 + 1e-6)
    np.testing.assert_array_equal(quaternion_xyzw(off),
                                  Rotation.from_matrix(off).as_quat(canonical=True))
    with pytest.raises(ValueError):
        quaternion_xyzw(np.diag([1.0, 1.0, -1.0]))


def test_quaternions_of_the_models_poses_are_scipys():
    """The plate and tip rotations of a bent arm take the fast path and give scipy's values."""
    from scipy.spatial.transform import Rotation  # noqa: PLC0415

    from origami_ros.sim.simulator import _quaternion_exact  # noqa: PLC0415

    sim = Simulator(5, ThermalParams.from_config(), [1.0])
    sim.command(np.array([20.0, 5.0, 0.0]))
    assert sim.step(0.02).ok
    Ts = np.asarray(sim.eq.plate_poses)[:, :3, :3]
    assert all(_quaternion_exact(R.tolist()) is not None for R in Ts)
    np.testing.assert_array_equal(quaternion_xyzw(Ts),
                                  Rotation.from_matrix(Ts).as_quat(canonical=True))


def test_immediate_ticks_are_capped_by_the_interval():
    """A tick on arrival runs only min_interval periods after the last one that ran."""
    from origami_ros.node_support.immediate_tick import ImmediateTicks  # noqa: PLC0415

    period = 0.01
    gate = ImmediateTicks()
    assert gate.allow(1.000, period, 0.5)              # the first command
    assert not gate.allow(1.004, period, 0.5)          # 0.4 periods later: waits for the timer
    assert gate.allow(1.0051, period, 0.5)             # 0.51 periods after the last that ran
    older = ImmediateTicks()
    assert older.allow(2.0, period, 1.0)
    assert not older.allow(2.009, period, 1.0)         # the older cap: a full period
    assert older.allow(2.0101, period, 1.0)


def test_the_tip_read_first_then_the_rest_is_what_one_read_gives():
    """sim_node publishes the tip before it reads the other sensors: same values, same noise."""
    arm = load_arm().with_values(sensors=SensorNoise(tip_noise_mm=0.5, temperature_noise_c=0.5,
                                                     tension_noise_rel=0.02))
    one, split = (Simulator(N, TH, arm=arm, seed=7) for _ in range(2))
    for d in ([10.0, 0.0, 0.0], [12.0, 3.0, 0.0], [12.0, 3.0, 0.0]):
        for s in (one, split):
            s.command(np.array(d))
            s.step(0.02)
        a = one.sense()
        tip = split.sense_tip()
        b = split.sense_rest(tip)
        assert b['tip_mm'] is tip
        assert np.linalg.norm(a['tip_mm'] - np.asarray(one.eq.tip_position)) > 0.0  # noisy
        for k in ('tip_mm', 'temperature_c', 'tension', 'displacement_mm'):
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
