"""policy_node through real topics: the node in a subprocess, the arm faked by the test node.

The fake arm (ros_helpers.FakeArm) publishes a straight arm's /joint_states, /vsj_stiffness,
/tip_pose and /collision at 50 Hz and acknowledges every command on /tendon_command_applied; the
test controls /stiffness_ready (transient-local) and watches /tendon_command, /episode_done and
/policy_node/status. Tests run in file order on one policy_node process.
"""
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import Trigger

from origami_ros.nodes.common import QOS_LATCHED

from ros_helpers import FakeArm, scripted_checkpoint, small_checkpoint

POLICY = 'origami_ros.nodes.policy_node'
RATE = 20.0
TIMEOUT = 0.3
EPS = 1e-12
ACTION = [1.0, 0.5, -1.0]     # the scripted policy's constant action: +5, +2.5, -5 mm per step


@pytest.fixture(scope='module')
def ckpt():
    return small_checkpoint()


@pytest.fixture(scope='module')
def scripted(ckpt, tmp_path_factory):
    return scripted_checkpoint(ckpt, tmp_path_factory.mktemp('ckpt') / 'scripted', ACTION)


def _expected(k0, k, step=0.005, dmax=0.170, start=(0.0, 0.0, 0.0)):
    """Commands of steps k0+1..k of the scripted policy (m)."""
    d, out = np.array(start, float), []
    for _ in range(k):
        d = np.clip(np.clip(d + 0.005 * np.array(ACTION), d - step, d + step), 0.0, dmax)
        out.append(d.copy())
    return np.array(out[k0:])


@pytest.fixture(scope='module')
def rig(module_process, test_node, scripted):
    tn = test_node
    arm = FakeArm(tn)
    ready = tn.publisher(Bool, '/stiffness_ready', QOS_LATCHED)
    ready.publish(Bool(data=False))
    cmds = tn.collect(Float64MultiArray, '/tendon_command', maxlen=5000)
    done = tn.collect(Bool, '/episode_done', qos=QOS_LATCHED)
    status = tn.collect(String, '/policy_node/status', qos=QOS_LATCHED)
    proc = module_process(POLICY, params={'checkpoint': str(scripted), 'rate_hz': RATE,
                                          'input_timeout': TIMEOUT, 'warn_period': 0.5})
    assert proc.wait_for_output('waiting for /stiffness_ready', 60, tn.executor), proc.output()
    yield dict(tn=tn, arm=arm, ready=ready, cmds=cmds, done=done, proc=proc, status=status)
    arm.close()


def _values(msgs):
    return np.array([list(m.data) for m in msgs])


def _new_episode(msgs, first):
    """The commands from the first one equal to ``first`` (the new episode's first step) on.

    Anything before it is the previous episode's last command(s).
    """
    vals = _values(msgs)
    hits = [i for i, v in enumerate(vals) if np.allclose(v, first, rtol=0, atol=1e-12)]
    assert hits, (vals, first)
    return vals[hits[0]:]


def _check_limits(vals, prev, step, dmax):
    assert vals.size and np.all(vals >= 0.0) and np.all(vals <= dmax + EPS), vals
    seq = np.vstack([prev, vals])
    assert np.all(np.abs(np.diff(seq, axis=0)) <= step + EPS), np.diff(seq, axis=0)


def test_commands_nothing_before_stiffness_ready(rig):
    tn = rig['tn']
    tn.spin_for(1.5)
    assert rig['arm'].count > 50                       # the inputs are there and fresh
    assert len(rig['cmds']) == 0
    assert rig['done'].last is not None and rig['done'].last.data is False


def test_commands_after_ready_within_limits(rig):
    tn, cmds = rig['tn'], rig['cmds']
    rig['ready'].publish(Bool(data=True))
    assert tn.spin_until(lambda: len(cmds) >= 10, 10), rig['proc'].output()
    vals = _values(cmds.msgs)
    assert vals.shape[1] == 3
    _check_limits(vals, np.zeros(3), 0.005, 0.170)    # from D = 0, 5 mm steps, [0, 0.17] m
    # exactly the environment's sequence: D += 5 mm * action, clamped at 0 (tendon 3)
    np.testing.assert_allclose(vals[:10], _expected(0, 10), rtol=0, atol=1e-12)


def test_holds_last_command_on_stale_inputs(rig):
    """Stale inputs: nothing is sent (the arm keeps its last command); fresh again: it steps."""
    tn, cmds, arm, proc = rig['tn'], rig['cmds'], rig['arm'], rig['proc']
    arm.running = False
    t_stop = time.monotonic()
    tn.spin_for(TIMEOUT + 1.2)
    late = [m for m, t in zip(cmds.msgs, cmds.times) if t > t_stop + TIMEOUT + 0.2]
    assert late == [], _values(late)
    assert 'holding (nothing sent)' in proc.output() and 'old' in proc.output()
    n0 = len(cmds)
    arm.running = True                                 # fresh inputs: it steps again
    assert tn.spin_until(lambda: len({tuple(m.data) for m in list(cmds.msgs)[n0:]}) >= 3, 5)
    vals = _values(list(cmds.msgs)[n0:])
    if np.allclose(vals[0], cmds.msgs[n0 - 1].data, rtol=0, atol=1e-12):
        # The fake arm drops commands while stopped, so the last one may still have been in
        # flight: the policy then waits, re-sends it once (``unapplied_timeout``) and steps on.
        assert 'the arm has not applied' in proc.output(), proc.output()
        vals = vals[1:]
    np.testing.assert_allclose(vals[0], _expected(n0, n0 + 1)[0], atol=1e-12)


def test_clamps_to_step_limit_and_range(rig):
    tn, cmds, proc = rig['tn'], rig['cmds'], rig['proc']
    # the arm released first, at the 5 mm limit (readiness lost ends a running episode with a
    # release), so the new episode below starts from a released arm, not with a long release
    # in 0.5 mm steps
    rig['ready'].publish(Bool(data=False))
    tn.spin_for(1.0)
    rig['arm'].reset()
    assert tn.spin_until(lambda: max(rig['arm'].applied) < 1e-9, 20), rig['arm'].applied
    res = tn.set_parameters('policy_node', {'step_limit': 0.0005})
    assert res is not None and all(r.successful for r in res), res
    # the range is read-only (issue 23: lowered under a loaded arm it cannot be obeyed at once)
    res = tn.set_parameters('policy_node', {'d_max': 0.001})
    assert not res[0].successful and 'd_max is read-only' in res[0].reason, res
    res = tn.set_parameters('policy_node', {'rate_hz': -5.0})
    assert not res[0].successful and 'rate_hz' in res[0].reason and '[0.1' in res[0].reason
    # a new episode from D = 0 with the new limits
    rig['ready'].publish(Bool(data=True))
    tn.spin_for(0.5)
    n0 = len(cmds)
    r = tn.call(Trigger, '/policy_node/restart')
    assert r is not None and r.success
    assert tn.spin_until(lambda: len(cmds) >= n0 + 8, 10)
    vals = _new_episode(list(cmds.msgs)[n0:], _expected(0, 1, step=0.0005)[0])
    # tendon 1 wants +5 mm per step: limited to 0.5 mm steps; tendon 3 stays at 0
    np.testing.assert_allclose(vals[:6], _expected(0, 6, step=0.0005), rtol=0, atol=1e-12)
    np.testing.assert_allclose(vals[:3, 0], [0.0005, 0.001, 0.0015], rtol=0, atol=1e-12)
    assert 'clamped to the step limit' in proc.output()


def test_bad_input_is_rejected_with_a_warning(rig):
    tn, cmds, proc, arm = rig['tn'], rig['cmds'], rig['proc'], rig['arm']
    js = JointState(name=['tendon_1', 'tendon_2', 'tendon_3'], position=[0.0, 0.0, 0.0])
    goal = PoseStamped()
    goal.header.frame_id = 'base_link'
    goal.pose.position.x = float('nan')
    far = PoseStamped()
    far.header.frame_id = 'world'
    bad = [(arm.pub_js, js), (arm.pub_s, Float64MultiArray(data=[float('nan')] * 15)),
           (arm.pub_s, Float64MultiArray(data=[1.0] * 12)),
           (tn.publisher(PoseStamped, '/goal_pose'), goal), (arm.pub_tip, far)]
    n0 = len(cmds)
    for _ in range(3):
        for pub, msg in bad:
            pub.publish(msg)
        tn.spin_for(0.1)
    tn.spin_for(0.5)
    out = proc.output()
    assert proc.alive()
    for why in ('/joint_states rejected: missing joint(s) vsj_1_1', '/vsj_stiffness: NaN',
                '/vsj_stiffness: expected 15 values, got 12', '/goal_pose position: NaN',
                "/tip_pose in frame 'world'"):
        assert why in out, (why, out[-3000:])
    assert len(cmds) > n0 and all(np.isfinite(m.data).all() for m in cmds.msgs)


def test_episode_done_after_max_steps(rig):
    tn, cmds, done = rig['tn'], rig['cmds'], rig['done']
    res = tn.set_parameters('policy_node', {'max_steps': 4, 'step_limit': 0.005})
    assert all(r.successful for r in res)
    n0 = len(cmds)
    r = tn.call(Trigger, '/policy_node/restart')
    assert r is not None and r.success
    assert tn.spin_until(lambda: done.last is not None and done.last.data is True, 10)
    tn.spin_for(0.5)
    new = _new_episode(list(cmds.msgs)[n0:], _expected(0, 1)[0])
    # the restart begins from D = 0 again; exactly max_steps commands, then nothing
    np.testing.assert_allclose(new, _expected(0, 4), rtol=0, atol=1e-12)


def _applied_before(arm_log, t):
    """The applied command the fake arm held at monotonic time ``t``."""
    before = [a for ta, a in arm_log if ta <= t]
    return np.array(before[-1] if before else [0.0, 0.0, 0.0])


def _check_resync(cmds, log, t0, step=0.005, latency=0.25):
    """Every command received after ``t0`` is within ``step`` of a recent applied command.

    One the arm held at most ``latency`` s before the command arrived (the policy's view lags
    the test's by a message).
    """
    for m, t in zip(cmds.msgs, cmds.times):
        if t >= t0:
            refs = [np.array(a) for ta, a in log if t - latency <= ta <= t]
            refs.append(_applied_before(log, t - latency))
            ok = any(np.all(np.abs(np.array(m.data) - r) <= step + EPS) for r in refs)
            assert ok, (list(m.data), refs[-1])


def _arm_log(tn, arm, seconds):
    log = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        log.append((time.monotonic(), list(arm.applied)))
        tn.spin_for(0.01)
    return log


def test_reset_of_the_arm_mid_episode_ends_it_without_a_jump(rig):
    """The arm's applied command jumps to 0 (a reset): the episode ends without a jump.

    The reason is on the status topic, and no command is ever more than 5 mm from the applied
    command.
    """
    tn, cmds, done, arm, status = rig['tn'], rig['cmds'], rig['done'], rig['arm'], rig['status']
    assert tn.set_parameters('policy_node', {'max_steps': -1})[0].successful
    assert tn.call(Trigger, '/policy_node/restart').success
    assert tn.spin_until(lambda: done.last.data is False, 5)
    assert tn.spin_until(lambda: max(arm.applied) > 0.03, 10)        # well into the episode
    # like a restarted simulator: commands in flight are lost, the applied command is 0
    arm.running = False
    tn.spin_for(0.1)
    t0 = time.monotonic()
    arm.reset()
    arm.running = True
    log = [(t0, [0.0, 0.0, 0.0])] + _arm_log(tn, arm, 1.5)
    assert done.last.data is True
    assert 'arm state jumped' in status.last.data, status.last.data
    _check_resync(cmds, log, t0)
    assert max(arm.applied) == 0.0


def test_ready_false_mid_episode_ends_it_and_releases_the_tendons(rig):
    tn, cmds, done, arm, status = rig['tn'], rig['cmds'], rig['done'], rig['arm'], rig['status']
    assert tn.call(Trigger, '/policy_node/restart').success
    assert tn.spin_until(lambda: max(arm.applied) > 0.04, 10)
    t0 = time.monotonic()
    log = [(t0, list(arm.applied))]
    rig['ready'].publish(Bool(data=False))
    log += _arm_log(tn, arm, 3.0)
    assert done.last.data is True and 'stiffness_ready turned false' in status.last.data
    assert status.last.data.startswith('done')
    assert arm.applied == [0.0, 0.0, 0.0]                           # released, 5 mm per step
    _check_resync(cmds, log, t0)
    rel = [np.array(m.data) for m, t in zip(cmds.msgs, cmds.times) if t > t0]
    assert len(rel) >= 8 and all(np.all(b <= a + EPS) for a, b in zip(rel, rel[1:]))
    rig['ready'].publish(Bool(data=True))
    assert tn.set_parameters('policy_node', {'max_steps': 0})[0].successful


@pytest.mark.parametrize('n_modules', [4])
def test_refuses_checkpoint_for_another_arm(node_process, ckpt, n_modules):
    p = node_process(POLICY, params={'checkpoint': str(ckpt), 'n_modules': n_modules})
    assert p.wait(30) == 2, p.output()
    out = p.output()
    assert '[ERROR] [policy_node]' in out and 'checkpoint' in out
    assert 'trained for a 5-module arm' in out and f'n_modules = {n_modules}' in out
    assert 'Traceback' not in out


def test_refuses_missing_checkpoint(node_process, tmp_path):
    p = node_process(POLICY, params={'checkpoint': str(tmp_path / 'nope')})
    assert p.wait(30) == 2, p.output()
    assert 'does not exist' in p.output() and 'Traceback' not in p.output()
