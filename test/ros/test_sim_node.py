"""sim_node through real topics: a node subprocess and a test-side rclpy node on a private domain.

One sim_node process serves the whole module (tests run in file order and build on its state:
heat the joints, move the tendons, feed bad input, reset); a second, short-lived one checks that a
bad parameter override is refused at start-up.
"""
import math
import subprocess
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from origami_ros.envs.collision import in_collision, obstacle_arrays
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel
from origami_ros.sim import thermal

from ros_helpers import PYTHON, NodeProcess, all_finite, float_array, module_domain_id, ros_env

N = 5
TAU = 0.4
RATE = 50.0
TASK = 'one_obstacle'
SIM = 'origami_ros.nodes.sim_node'


@pytest.fixture(scope='module')
def fm():
    m = ForwardModel(n_modules=N)
    m.solve(np.zeros(3), np.full(3 * N, 1.0))   # compile / load the numba cache before the node
    return m


@pytest.fixture(scope='module')
def sim(module_process, test_node, fm):
    proc = module_process(SIM, params={'tau': TAU, 'task': TASK, 'warn_period': 1.0})
    tn = test_node
    topics = dict(
        tip=tn.collect(PoseStamped, '/tip_pose', maxlen=2000),
        js=tn.collect(JointState, '/joint_states', maxlen=2000),
        plates=tn.collect(PoseArray, '/plate_poses', maxlen=200),
        stiff=tn.collect(Float64MultiArray, '/vsj_stiffness', maxlen=2000),
        temp=tn.collect(Float64MultiArray, '/vsj_temperature', maxlen=2000),
        coll=tn.collect(Bool, '/collision', maxlen=200),
        markers=tn.collect(MarkerArray, '/markers', maxlen=50),
    )
    ok = tn.spin_until(lambda: len(topics['tip']) > 0 and len(topics['markers']) > 0, 60)
    assert ok, f'sim_node did not publish; output:\n{proc.output()}'
    pubs = dict(cmd=tn.publisher(Float64MultiArray, '/tendon_command'),
                heat=tn.publisher(Float64MultiArray, '/vsj_heater_setpoints'))
    assert tn.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 10)
    return dict(proc=proc, tn=tn, pubs=pubs, **topics)


def _settle(sim, pred, timeout=10.0):
    return sim['tn'].spin_until(pred, timeout)


def _check_all_finite(sim):
    for k in ('tip', 'js', 'plates', 'stiff', 'temp', 'markers'):
        for m in list(sim[k]):
            assert all_finite(m), f'non-finite value published on {k}: {m}'


def test_publishes_at_rate_with_frame(sim):
    tn, tip = sim['tn'], sim['tip']
    tn.spin_for(0.5)
    t0 = time.monotonic()
    tn.spin_for(3.0)
    # the publisher's rate, from the stamps it gave the 3 s of messages: a stall of this test
    # process at either end of the window (messages arriving just after it) does not count,
    # a tick the node missed does (its stamps leave the gap)
    got = [m for t, m in zip(tip.times, tip.msgs) if t >= t0]
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in got]
    assert len(got) >= 100, f'{len(got)} /tip_pose messages in 3 s'
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    rate = (len(got) - 1) / (stamps[-1] - stamps[0])
    assert rate >= 0.9 * RATE, f'/tip_pose at {rate:.1f} Hz < 90% of {RATE} Hz'
    m = tip.last
    assert m.header.frame_id == 'base_link' and m.header.stamp.sec > 0
    # straight arm at start: tip at z = 37.5 N + 1.5 mm
    assert m.pose.position.z == pytest.approx((37.5 * N + 1.5) * 1e-3, abs=1e-9)
    js = sim['js'].last
    assert js.name[:3] == ['tendon_1', 'tendon_2', 'tendon_3']
    assert js.name[3:3 + 3 * N] == [f'vsj_{j}_{k}' for j in range(1, N + 1) for k in (1, 2, 3)]
    assert js.name[3 + 3 * N:] == ['tendon_1_command', 'tendon_2_command', 'tendon_3_command']
    assert len(js.position) == len(js.effort) == 6 + 3 * N
    assert len(sim['plates'].last.poses) == N + 1
    np.testing.assert_allclose(sim['temp'].last.data, 25.0)
    np.testing.assert_allclose(sim['stiff'].last.data, 2.5)
    assert sim['coll'].last.data is False
    ns = {mk.ns for ma in sim['markers'].msgs for mk in ma.markers}
    assert {'links', 'plates', 'obstacles', 'goal'} <= ns
    _check_all_finite(sim)


def _applied(js):
    """The applied command (``tendon_<k>_command``) of a JointState, m."""
    idx = {n: i for i, n in enumerate(js.name)}
    return np.array([js.position[idx[f'tendon_{k}_command']] for k in (1, 2, 3)])


def test_cold_joints_stall_a_pull_with_a_warning(sim):
    """At ambient every joint is rigid: a pull stalls at the force limit.

    The tip does not move, the node says why (once, rate-limited) and reports the applied
    command.
    """
    tn, proc = sim['tn'], sim['proc']
    z0 = sim['tip'].last.pose.position.z
    for _ in range(20):
        sim['pubs']['cmd'].publish(float_array([0.02, 0.0, 0.0]))
        tn.spin_for(0.05)
    assert tn.spin_until(lambda: 'stalls at the force limit' in proc.output(), 5), proc.output()
    out = proc.output()
    assert out.count('stalls at the force limit') == 1, out       # rate-limited
    assert 'Heat the joints first' in out
    assert abs(sim['tip'].last.pose.position.z - z0) < 1e-9        # the tip did not move
    np.testing.assert_allclose(sim['js'].last.position[:3], 0.0, atol=1e-9)
    assert tn.spin_until(lambda: np.allclose(_applied(sim['js'].last), [0.02, 0.0, 0.0],
                                             atol=1e-12), 5)
    sim['pubs']['cmd'].publish(float_array([0.0, 0.0, 0.0]))
    assert tn.spin_until(lambda: np.allclose(_applied(sim['js'].last), 0.0, atol=0), 5)


def test_heaters_follow_setpoints_with_lag_and_curve(sim):
    tn, temp, stiff = sim['tn'], sim['temp'], sim['stiff']
    T_set = 90.0
    tn.spin_for(0.1)
    temp.clear()
    stiff.clear()
    sim['pubs']['heat'].publish(float_array([T_set] * (3 * N)))
    assert _settle(sim, lambda: temp.last is not None and min(temp.last.data) > 89.0, 15), \
        'temperatures did not approach the setpoint'
    T = np.array([m.data for m in temp.msgs])
    t = np.array(temp.times)
    # monotonic approach, no overshoot, all joints alike
    assert np.all(np.diff(T, axis=0) >= -1e-12) and np.all(T <= T_set + 1e-9)
    # time constant from the decay of (T_set - T) over the window where it is well resolved
    gap = T_set - T[:, 0]
    sel = np.flatnonzero((gap < 60.0) & (gap > 3.0))
    i0, i1 = sel[0], sel[-1]
    tau_est = (t[i1] - t[i0]) / math.log(gap[i0] / gap[i1])
    assert tau_est == pytest.approx(TAU, rel=0.15), f'lag time constant {tau_est:.3f} s'
    # and the per-tick decay ratio matches exp(-dt/tau) with dt = 1/rate
    ratio = np.median(gap[sel[1:]] / gap[sel[:-1]])
    assert ratio == pytest.approx(math.exp(-1.0 / RATE / TAU), rel=0.02)
    # stiffness follows the thermoplastic curve: every stiffness sample is curve(T) of a
    # temperature sample published in the same tick
    Tall = np.array([m.data for m in temp.msgs])
    for m in stiff.msgs:
        s = np.asarray(m.data)
        err = np.abs(thermal.stiffness_from_temperature(Tall) - s).max(axis=1)
        assert err.min() < 1e-9, 'stiffness is not the curve of any published temperature'
    assert _settle(sim, lambda: np.allclose(stiff.last.data, 0.4, atol=0), 5)


def _wait_js(sim, D_m, timeout=10.0):
    def ok():
        js = sim['js'].last
        return js is not None and np.allclose(js.position[:3], D_m, atol=1e-7)
    return _settle(sim, ok, timeout)


def _matrix_of_quaternion(q):
    """Rotation matrix of a unit quaternion (x, y, z, w), the textbook formula."""
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _tip_matches(sim, eq, atol_m=1e-6):
    tn = sim['tn']
    tn.spin_for(0.1)
    p = sim['tip'].last.pose
    got = np.array([p.position.x, p.position.y, p.position.z])
    np.testing.assert_allclose(got, eq.tip_position * 1e-3, atol=atol_m)
    q_got = np.array([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])
    np.testing.assert_allclose(_matrix_of_quaternion(q_got), eq.tip_rotation, atol=1e-9)
    assert q_got[3] >= 0.0
    js = sim['js'].last
    np.testing.assert_allclose(js.position[:3], eq.tendon_displacement * 1e-3, atol=1e-9)
    np.testing.assert_allclose(js.effort[:3], eq.tendon_tension, atol=1e-9)
    np.testing.assert_allclose(js.position[3:3 + 3 * N], eq.vsj_angles.reshape(-1), atol=1e-7)
    np.testing.assert_allclose(_applied(js), eq.command * 1e-3, atol=1e-12)
    pl = sim['plates'].last.poses
    np.testing.assert_allclose([pl[-1].position.x, pl[-1].position.y, pl[-1].position.z],
                               eq.plate_poses[-1][:3, 3] * 1e-3, atol=atol_m)


def test_tendon_command_moves_tip_like_forward_model(sim, fm):
    S = np.full(3 * N, 0.4)      # all joints on the soft plateau after the previous test
    np.testing.assert_allclose(sim['stiff'].last.data, S, atol=0)
    D1 = np.array([40.0, 0.0, 0.0])
    sim['pubs']['cmd'].publish(float_array(D1 * 1e-3))
    eq1 = fm.solve(D1, S)
    assert eq1.converged
    assert _wait_js(sim, eq1.tendon_displacement * 1e-3), 'tendon did not reach the command'
    _tip_matches(sim, eq1)
    assert np.linalg.norm(eq1.tip_position[:2]) > 20.0   # the tip really moved sideways
    # a second command continues quasi-statically from the first equilibrium
    D2 = np.array([40.0, 25.0, 0.0])
    sim['pubs']['cmd'].publish(float_array(D2 * 1e-3))
    eq2 = fm.solve(D2, S, start=eq1)
    assert _wait_js(sim, eq2.tendon_displacement * 1e-3)
    _tip_matches(sim, eq2)
    # into the obstacle of the task: /collision follows the collision check
    D3 = np.array([80.0, 0.0, 0.0])
    sim['pubs']['cmd'].publish(float_array(D3 * 1e-3))
    eq3 = fm.solve(D3, S, start=eq2)
    assert _wait_js(sim, eq3.tendon_displacement * 1e-3)
    _tip_matches(sim, eq3)
    obstacles = obstacle_arrays(load_task(TASK).obstacles)
    expect = bool(in_collision(eq3.plate_poses, obstacles, 1.0))
    assert expect, 'test setup: D3 is meant to collide'
    assert _settle(sim, lambda: sim['coll'].last.data is expect, 3)
    _check_all_finite(sim)


# one message per kind of problem (warnings are rate-limited per topic and kind)
BAD_COMMANDS = [
    ([math.nan, 0.0, 0.0], '/tendon_command: NaN at index 0'),
    ([0.0, math.inf, 0.0], '/tendon_command: infinity at index 1'),
    ([0.01], '/tendon_command: expected 3 values, got 1'),
]
BAD_SETPOINTS = [
    ([50.0] * 4, f'/vsj_heater_setpoints: expected {3 * N} values, got 4'),
    ([math.nan] + [50.0] * (3 * N - 1), '/vsj_heater_setpoints: NaN at index 0'),
    ([50.0] * (3 * N - 1) + [-math.inf], f'/vsj_heater_setpoints: infinity at index {3 * N - 1}'),
]


def test_bad_input_is_rejected_or_clamped(sim):
    tn, proc, pubs = sim['tn'], sim['proc'], sim['pubs']
    n_tip = len(sim['tip'].msgs)
    before = sim['js'].last.position[:3].tolist()
    for data, _ in BAD_COMMANDS:
        pubs['cmd'].publish(float_array(data))
        tn.spin_for(0.03)
    for data, _ in BAD_SETPOINTS:
        pubs['heat'].publish(float_array(data))
        tn.spin_for(0.03)
    # a flood of the same problem (also an empty and a too long command) gives one warning per
    # warn_period (1 s) and kind, not one per message
    for i in range(40):
        pubs['cmd'].publish(float_array([math.nan, 0.0, 0.0] if i % 4 else [0.01] * (i % 8)))
        tn.spin_for(0.01)
    tn.spin_for(0.5)
    assert proc.alive()
    out = proc.output()
    for _, needle in BAD_COMMANDS + BAD_SETPOINTS:
        assert needle in out, f'no warning mentioning {needle!r}:\n{out}'
    assert out.count('/tendon_command: NaN') <= 2, out
    assert out.count('/tendon_command: expected 3 values') <= 2, out
    # rejected commands keep the previous command
    np.testing.assert_allclose(sim['js'].last.position[:3], before, atol=1e-12)

    # out of range: clamped with a warning (negative -> 0, huge -> 0.170 m)
    pubs['cmd'].publish(float_array([-1.0, 0.0, 0.0]))
    assert _wait_js(sim, [0.0, 0.0, 0.0], 10)
    pubs['cmd'].publish(float_array([1e300, 0.0, 0.0]))
    assert _settle(sim, lambda: sim['js'].last.position[0] > 0.05, 10)
    pubs['heat'].publish(float_array([1e9] * (3 * N)))
    pubs['heat'].publish(float_array([-1e9] * (3 * N)))
    pubs['heat'].publish(float_array([200.0] * (3 * N)))
    tn.spin_for(1.0)
    out = proc.output()
    assert 'outside [0.0, 0.17] m, clamped' in out
    assert '/vsj_heater_setpoints: value(s)' in out and 'clamped to the safe heater range' in out
    assert max(max(m.data) for m in sim['temp'].msgs) <= 90.0 + 1e-9
    assert proc.alive()
    assert len(sim['tip'].msgs) > n_tip + 40, 'sim_node stopped publishing'
    _check_all_finite(sim)
    assert 'Traceback' not in out


def test_bad_parameter_is_refused_with_name_and_range(sim):
    tn = sim['tn']
    res = tn.set_parameters('sim_node', {'rate_hz': -5.0})
    assert res is not None and not res[0].successful
    assert 'rate_hz' in res[0].reason and '[1.0, 1000.0]' in res[0].reason, res[0].reason
    res = tn.set_parameters('sim_node', {'rate_hz': 'fast'})
    assert not res[0].successful and 'rate_hz' in res[0].reason
    res = tn.set_parameters('sim_node', {'n_modules': 4})
    assert not res[0].successful and 'n_modules' in res[0].reason
    res = tn.set_parameters('sim_node', {'initial_stiffness': [0.1, 1.0, 1.0]})
    assert not res[0].successful and 'initial_stiffness' in res[0].reason \
        and '[0.4, 2.5]' in res[0].reason
    res = tn.set_parameters('sim_node', {'setpoint_min': 95.0})
    assert not res[0].successful and 'setpoint_min' in res[0].reason
    # an integer is accepted for a double and stored as a double
    res = tn.set_parameters('sim_node', {'tau': 1})
    assert res[0].successful, res[0].reason
    vals = tn.get_parameters('sim_node', ['tau', 'rate_hz'])
    assert vals['tau'] == 1.0 and isinstance(vals['tau'], float) and vals['rate_hz'] == RATE
    assert tn.set_parameters('sim_node', {'tau': TAU})[0].successful
    assert sim['proc'].alive()


def test_reset_service(sim):
    tn = sim['tn']
    res = tn.call(Trigger, '/reset', timeout=10)
    assert res is not None and res.success, res
    assert 'ambient' in res.message
    t = time.monotonic()
    tn.spin_for(0.5)
    # a temperature published just before the reset may still arrive after the service's
    # response (DDS orders neither topics against services nor one topic against another), so
    # from the first ambient reading on, every reading is ambient, and there are several
    got = sim['temp'].since(t)
    first = next((i for i, m in enumerate(got) if np.allclose(m.data, 25.0)), len(got))
    assert first <= 2 and len(got) - first >= 5, [list(m.data[:1]) for m in got]
    for m in got[first:]:
        np.testing.assert_allclose(m.data, 25.0)
    np.testing.assert_allclose(sim['stiff'].last.data, 2.5)
    js = sim['js'].last
    np.testing.assert_allclose(js.position, 0.0, atol=1e-12)
    z = sim['tip'].last.pose.position.z
    assert z == pytest.approx((37.5 * N + 1.5) * 1e-3, abs=1e-9)
    assert sim['coll'].last.data is False


def test_max_command_step_refuses_a_jump_and_follows_steps(sim):
    """With ``max_command_step`` the arm refuses a command that jumps from its applied one.

    A 20 mm jump from the released arm is refused (warning naming the limit; the applied command
    stays 0); 5 mm steps are followed; 0 turns the guard off again (the arm's
    own layer of the re-synchronisation rule).
    """
    tn, proc, cmd = sim['tn'], sim['proc'], sim['pubs']['cmd']
    cmd.publish(float_array([0.0, 0.0, 0.0]))
    assert tn.spin_until(lambda: np.allclose(_applied(sim['js'].last), 0.0, atol=0), 5)
    assert tn.set_parameters('sim_node', {'max_command_step': 0.005})[0].successful
    cmd.publish(float_array([0.02, 0.0, 0.0]))
    assert tn.spin_until(lambda: 'refused: more than max_command_step' in proc.output(), 5), \
        proc.output()[-2000:]
    assert 'tendon(s) [1]' in proc.output()
    tn.spin_for(0.3)
    np.testing.assert_allclose(_applied(sim['js'].last), 0.0, atol=0)
    for k in range(1, 5):                       # 5 mm steps, each after the arm applied the last
        cmd.publish(float_array([0.005 * k, 0.0, 0.0]))
        assert tn.spin_until(lambda k=k: np.allclose(_applied(sim['js'].last),
                                                     [0.005 * k, 0.0, 0.0], atol=1e-12), 5)
    assert tn.set_parameters('sim_node', {'max_command_step': 0.0})[0].successful
    cmd.publish(float_array([0.0, 0.0, 0.0]))
    assert tn.spin_until(lambda: np.allclose(_applied(sim['js'].last), 0.0, atol=0), 5)


def test_topic_echo_cli(sim, request):
    env = ros_env(module_domain_id(request))
    r = subprocess.run([PYTHON, '-m', 'origami_ros.cli.topic_echo', '/tip_pose', '--count', '2',
                        '--timeout', '20'], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count('frame_id: base_link') == 2 and r.stdout.count('---') == 2
    assert 'orientation:' in r.stdout


def test_clean_shutdown_on_sigint(sim):
    proc = sim['proc']
    rc = proc.stop()
    assert rc == 0, proc.output()
    assert 'Traceback' not in proc.output()


def test_bad_override_refused_at_startup(request):
    p = NodeProcess(SIM, params={'rate_hz': -5}, domain_id=module_domain_id(request)).start()
    rc = p.wait(30)
    out = p.output()
    p.stop()
    assert rc == 2, out
    assert 'rate_hz' in out and '[1.0, 1000.0]' in out and 'Traceback' not in out
