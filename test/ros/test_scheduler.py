"""stiffness_scheduler through real topics.

First against a scripted arm (the test node publishes /joint_states and /vsj_stiffness), then end
to end with sim_node (short heater time constant so the joints settle in a few seconds).
"""
import json
import math
import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray

from origami_ros.control.design_file import load_design_stiffness
from origami_ros.nodes.common import QOS_LATCHED
from origami_ros.sim import thermal

from ros_helpers import TestNode, domain_id_for, float_array

N = 5
NV = 3 * N
SCHED = 'origami_ros.nodes.stiffness_scheduler'
SETTLE = 0.5


def joint_states(tension=0.0, disp=0.0):
    js = JointState()
    js.name = ['tendon_1', 'tendon_2', 'tendon_3'] + \
        [f'vsj_{j}_{k}' for j in range(1, N + 1) for k in (1, 2, 3)]
    js.position = [float(disp), 0.0, 0.0] + [0.0] * NV
    js.effort = [float(tension), 0.0, 0.0] + [0.0] * NV
    return js


class FakeArm:
    """Publishes /joint_states and /vsj_stiffness at 20 Hz from mutable state."""

    def __init__(self, tn):
        self.tension, self.disp = 0.0, 0.0
        self.stiffness = np.full(NV, 2.5)
        self.pub_js = tn.publisher(JointState, '/joint_states')
        self.pub_s = tn.publisher(Float64MultiArray, '/vsj_stiffness')
        self.timer = tn.node.create_timer(0.05, self.tick)

    def tick(self):
        self.pub_js.publish(joint_states(self.tension, self.disp))
        self.pub_s.publish(float_array(self.stiffness))


@pytest.fixture(scope='module')
def rig(module_process, test_node):
    tn = test_node
    arm = FakeArm(tn)
    arm.tension = 0.1                                # loaded from the start
    sp = tn.collect(Float64MultiArray, '/vsj_heater_setpoints')
    ready = tn.collect(Bool, '/stiffness_ready', qos=QOS_LATCHED)
    target_pub = tn.publisher(Float64MultiArray, '/target_stiffness')
    proc = module_process(SCHED, params={'target_stiffness': [1.0], 'settle_time': SETTLE,
                                         'tolerance': 0.05, 'warn_period': 5.0})
    assert tn.spin_until(lambda: len(ready) > 0, 60), proc.output()
    return dict(tn=tn, arm=arm, sp=sp, ready=ready, target=target_pub, proc=proc)


def test_waits_while_loaded_and_says_so(rig):
    tn, proc = rig['tn'], rig['proc']
    assert rig['ready'].last.data is False          # latched initial value
    tn.spin_for(1.5)
    assert len(rig['sp']) == 0, 'setpoints published while the tendons carry load'
    out = proc.output()
    assert 'waiting to change stiffness' in out and 'loaded' in out, out
    # rate-limited: at most one 'no joint states yet' and one 'loaded' message in 1.5 s
    assert out.count('waiting to change stiffness') <= 2, 'waiting message is not rate-limited'
    # a displaced (but slack) tendon is not released either
    rig['arm'].tension, rig['arm'].disp = 0.0, 0.01
    tn.spin_for(0.5)
    assert len(rig['sp']) == 0


def test_applies_when_released_and_flips_ready(rig):
    tn, arm, sp, ready = rig['tn'], rig['arm'], rig['sp'], rig['ready']
    arm.tension, arm.disp = 0.0, 0.0
    assert tn.spin_until(lambda: len(sp) > 0, 5), rig['proc'].output()
    np.testing.assert_allclose(sp.last.data, thermal.temperature_for_stiffness(np.full(NV, 1.0)))
    assert ready.last.data is False
    # the joints have not reached the target yet: not ready
    arm.stiffness = np.full(NV, 1.2)
    tn.spin_for(SETTLE + 0.3)
    assert ready.last.data is False
    # within tolerance: ready after the settle time, not before
    arm.stiffness = np.full(NV, 1.0) + 0.03 * np.sin(np.arange(NV))
    t_in = time.monotonic()
    assert tn.spin_until(lambda: ready.last.data is True, 5)
    assert time.monotonic() - t_in >= SETTLE - 0.05


def test_new_target_turns_ready_false_and_waits_for_release(rig):
    tn, arm, sp, ready = rig['tn'], rig['arm'], rig['sp'], rig['ready']
    assert ready.last.data is True
    arm.tension = 0.05                               # load the tendons, then change the target
    tn.spin_for(0.2)
    n_sp = len(sp)
    t0 = time.monotonic()
    rig['target'].publish(float_array([0.5] * NV))
    assert tn.spin_until(lambda: ready.last.data is False, 2)
    assert time.monotonic() - t0 < 1.0
    tn.spin_for(0.5)
    new = thermal.temperature_for_stiffness(np.full(NV, 0.5))
    assert not any(np.allclose(m.data, new) for m in sp.since(t0)), 'applied while loaded'
    assert 'waiting to change stiffness' in rig['proc'].output()[-3000:]
    arm.tension = 0.0
    assert tn.spin_until(lambda: sp.last is not None and np.allclose(sp.last.data, new), 3)
    assert len(sp) > n_sp
    arm.stiffness = np.full(NV, 0.5)
    assert tn.spin_until(lambda: ready.last.data is True, 5)
    # leaving the tolerance (e.g. the arm was reset) turns ready false
    arm.stiffness = np.full(NV, 2.5)
    assert tn.spin_until(lambda: ready.last.data is False, 2)


def test_bad_targets_are_rejected(rig):
    tn, proc = rig['tn'], rig['proc']
    for data in ([math.nan] * NV, [1.0] * 4, [3.0] * NV, [0.1] * NV):
        rig['target'].publish(float_array(data))
        tn.spin_for(0.05)
    tn.spin_for(0.3)
    out = proc.output()
    assert proc.alive()
    assert 'NaN' in out and f'expected 1 or {NV} values, got 4' in out
    assert 'outside [0.4, 2.5]' in out and 'target ignored' in out
    # the last good target (0.5) is still the one in force
    assert np.allclose(rig['sp'].last.data, thermal.temperature_for_stiffness(np.full(NV, 0.5)))
    res = tn.set_parameters('stiffness_scheduler', {'tolerance': -1.0})
    assert not res[0].successful and 'tolerance' in res[0].reason
    assert proc.stop() == 0 and 'Traceback' not in proc.output()


def test_design_file_loading(tmp_path):
    d = tmp_path / 'ckpt'
    d.mkdir()
    (d / 'design.json').write_text(json.dumps({'stiffness': [0.5] * NV, 'task': 'x'}))
    np.testing.assert_allclose(load_design_stiffness(str(d)), 0.5)
    np.testing.assert_allclose(load_design_stiffness(str(d / 'design.json')), 0.5)
    (tmp_path / 'bad.json').write_text(json.dumps({'S': [1.0]}))
    with pytest.raises(KeyError, match='stiffness'):
        load_design_stiffness(str(tmp_path / 'bad.json'))
    with pytest.raises(OSError):
        load_design_stiffness(str(tmp_path / 'missing'))


@pytest.fixture
def e2e_node():
    # own domain: the scripted arm of the tests above keeps publishing on the module's domain
    dom = domain_id_for(__name__ + '.e2e')
    tn = TestNode('test_e2e', domain_id=dom)
    yield tn, dom
    tn.close()


def test_end_to_end_with_sim_node(node_process, e2e_node, tmp_path):
    tn, dom = e2e_node
    target = np.array([0.6, 2.5, 1.2] * N)
    (tmp_path / 'design.json').write_text(json.dumps({'stiffness': target.tolist()}))
    ready = tn.collect(Bool, '/stiffness_ready', qos=QOS_LATCHED)
    stiff = tn.collect(Float64MultiArray, '/vsj_stiffness')
    js = tn.collect(JointState, '/joint_states', maxlen=100)
    cmd = tn.publisher(Float64MultiArray, '/tendon_command')
    sim = node_process('origami_ros.nodes.sim_node', params={'tau': 0.3, 'marker_rate_hz': 0.0},
                       domain_id=dom)
    sched = node_process(SCHED, params={'design_file': str(tmp_path), 'settle_time': SETTLE},
                         domain_id=dom)
    assert tn.spin_until(lambda: ready.last is not None and ready.last.data is True, 60), \
        sched.output() + sim.output()
    # (discovery between this process and sim_node can lag the scheduler's on a busy machine)
    assert tn.spin_until(lambda: stiff.last is not None, 10)
    assert np.all(np.abs(np.asarray(stiff.last.data) - target) <= 0.05)
    # load the tendons: tendon 1 folds the soft (0.6) joints of face 1 and carries tension
    assert tn.spin_until(lambda: cmd.get_subscription_count() > 0, 10)
    cmd.publish(float_array([0.02, 0.0, 0.0]))
    tn.spin_for(0.5)
    tgt = tn.publisher(Float64MultiArray, '/target_stiffness')
    assert tn.spin_until(lambda: tgt.get_subscription_count() > 0, 10)
    tgt.publish(float_array([0.9] * NV))
    assert tn.spin_until(lambda: ready.last.data is False, 3)
    tn.spin_for(1.0)
    assert 'waiting to change stiffness' in sched.output()
    assert ready.last.data is False
    cmd.publish(float_array([0.0, 0.0, 0.0]))        # release: the new target is applied
    # a released tendon carries no tension (model.md: where the multiplier is not unique, the
    # smallest consistent value, 0 for a slack tendon); the scheduler relies on it
    assert tn.spin_until(lambda: js.last is not None and abs(js.last.position[0]) < 1e-9, 10)
    tn.spin_for(0.2)
    assert js.last.effort[0] <= 1e-3, \
        f'sim_node/ForwardModel reports tension {js.last.effort[0]} on a released tendon (D = 0)'
    assert tn.spin_until(lambda: ready.last.data is True, 30), sched.output()
    np.testing.assert_allclose(stiff.last.data, 0.9, atol=0.05)
    assert sched.stop() == 0 and sim.stop() == 0


def test_restart_on_joints_that_meet_the_target_keeps_readiness(node_process, e2e_node):
    """A scheduler restarted on joints that meet its target keeps readiness.

    (Re)started while the joints already have its target and the tendons carry
    load (mid-episode), it applies the target at once and never publishes false; a
    target the joints do not meet then turns it false and waits for release.
    """
    tn, dom = e2e_node
    arm = FakeArm(tn)
    arm.stiffness = np.full(NV, 1.0)
    arm.tension, arm.disp = 0.08, 0.03                 # loaded: an episode is running
    ready = tn.collect(Bool, '/stiffness_ready', qos=QOS_LATCHED)
    sp = tn.collect(Float64MultiArray, '/vsj_heater_setpoints')
    proc = node_process(SCHED, params={'target_stiffness': [1.0], 'settle_time': SETTLE},
                        domain_id=dom)
    assert tn.spin_until(lambda: len(ready) > 0, 60), proc.output()
    tn.spin_for(0.5)
    assert [m.data for m in ready] == [True], proc.output()
    np.testing.assert_allclose(sp.last.data, thermal.temperature_for_stiffness(np.full(NV, 1.0)))
    assert 'already meet' in proc.output()
    res = tn.set_parameters('stiffness_scheduler', {'target_stiffness': [0.5]})
    assert res[0].successful
    assert tn.spin_until(lambda: ready.last.data is False, 3)
    tn.spin_for(0.5)
    assert 'waiting to change stiffness' in proc.output()
    tn.node.destroy_timer(arm.timer)
    assert proc.stop() == 0
