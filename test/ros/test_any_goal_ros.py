"""Any goal over ROS: real sim_node, scheduler and policy_node processes.

The test node publishes /goal_pose and watches /goal_status (JSON), /target_stiffness,
/tendon_command and /joint_states. It checks the order of the reconfiguration (plan, tendons
commanded to 0 and seen released, new stiffness target, /stiffness_ready, drive), two goals in a
row, an infeasible goal refused with the arm left as it is, a pre-empting goal, and the
simulator's ``/reset`` mid-episode (a terminal, aborted outcome).
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import Trigger

from origami_ros.design.planner import SCENARIO_GOOD
from origami_ros.locate import default_checkpoint
from origami_ros.nodes.common import QOS_LATCHED
from origami_ros.nodes.policy_node import QOS_STATUS

from ros_helpers import applied_mm, check_commands_follow_applied, qos_history

GOALS_MM = [[-55.0, 5.0, 45.0], [-45.0, -10.0, 60.0]]
FAR_MM = [-300.0, 0.0, 50.0]
RATE = 20.0


@pytest.fixture(scope='module')
def rig(module_process, test_node):
    ck = default_checkpoint('one_obstacle', 'any_goal')
    assert ck is not None, 'the shipped checkpoints/one_obstacle/any_goal is missing'
    tn = test_node
    status = tn.collect(String, '/goal_status', qos=QOS_STATUS, maxlen=1000)
    targets = tn.collect(Float64MultiArray, '/target_stiffness', maxlen=100)
    cmds = tn.collect(Float64MultiArray, '/tendon_command', maxlen=20000)
    joints = tn.collect(JointState, '/joint_states', maxlen=200)
    goal_pub = tn.publisher(PoseStamped, '/goal_pose')
    sim = module_process('origami_ros.nodes.sim_node', params={'task': 'one_obstacle',
                                                               'tau': 0.1})
    sched = module_process('origami_ros.nodes.stiffness_scheduler',
                           params={'settle_time': 0.5, 'design_file': str(ck)})
    pol = module_process('origami_ros.nodes.policy_node',
                         params={'checkpoint': str(ck), 'rate_hz': RATE,
                                 'planner_time_limit': 3.0})
    assert pol.wait_for_output('any goal: waiting for /goal_pose', 90, tn.executor), pol.output()
    assert tn.wait_for_subscriber('/goal_pose', 30)
    yield dict(tn=tn, status=status, targets=targets, cmds=cmds, joints=joints, pub=goal_pub,
               procs=(sim, sched, pol))


def _send(rig, goal_mm):
    """Publish a goal; returns the monotonic time just before (statuses after it are its own)."""
    t = time.monotonic()
    m = PoseStamped()
    m.header.frame_id = 'base_link'
    m.pose.position.x, m.pose.position.y, m.pose.position.z = (v * 1e-3 for v in goal_mm)
    m.pose.orientation.w = 1.0
    rig['pub'].publish(m)
    return t


def _statuses(rig, since=0.0):
    return [json.loads(m.data) for m in rig['status'].since(since)]


def _of(rig, goal_mm, since):
    """The statuses of ``goal_mm`` received since ``since``, in order."""
    return [s['status'] for s in _statuses(rig, since)
            if s['goal_mm'] is not None and np.allclose(s['goal_mm'], goal_mm, atol=1e-3)]


def _wait_status(rig, goal_mm, kinds, since, timeout=90.0):
    def find():
        for s in _statuses(rig, since):
            if s['status'] in kinds and s['goal_mm'] is not None \
                    and np.allclose(s['goal_mm'], goal_mm, atol=1e-3):
                return s
        return None
    assert rig['tn'].spin_until(lambda: find() is not None, timeout), (
        _statuses(rig), rig['procs'][2].output()[-3000:])
    return find()


def _measured_tendons_mm(msg):
    idx = {n: i for i, n in enumerate(msg.name)}
    return np.array([msg.position[idx[f'tendon_{k}']] for k in (1, 2, 3)]) * 1e3


def test_two_goals_in_a_row_follow_the_order(rig):
    for g in GOALS_MM:
        n_targets = len(rig['targets'])
        t_sent = _send(rig, g)
        done = _wait_status(rig, g, ('done',), t_sent, timeout=120)
        seq = _of(rig, g, t_sent)
        assert seq == ['planning', 'releasing', 'heating', 'driving', 'done'], seq
        # exactly one new target, the planned stiffness, sent after the release
        assert len(rig['targets']) == n_targets + 1
        rec = next(s for s in _statuses(rig, t_sent) if s['status'] == 'releasing')
        planned = rec['stiffness']
        # the planner's rating travels with the plan (rated robust only with a good score)
        assert isinstance(rec['rated_robust'], bool)
        assert rec['rated_robust'] == (rec['scenario_score'] is not None
                                       and rec['scenario_score'] >= SCENARIO_GOOD)
        np.testing.assert_allclose(rig['targets'].last.data, planned, atol=1e-4)
        assert np.all(np.isfinite(done['final_tip_mm']))
        assert done['final_distance_mm'] == pytest.approx(
            np.linalg.norm(np.subtract(done['final_tip_mm'], g)), abs=1e-2)
        assert isinstance(done['success'], bool) and isinstance(done['collided'], bool)
        # no command pulls a tendon more than the 5 mm step limit beyond the previous one
        # (releasing may drop a stalled tendon's command to its measured displacement at once)
        cmds = np.array([list(m.data) for m in rig['cmds'].since(t_sent)]) * 1e3
        if len(cmds) > 1:
            assert np.diff(cmds, axis=0).max() <= 5.0 + 1e-6
        assert np.all(cmds >= -1e-9) and np.all(cmds <= 170.0 + 1e-9)


def test_release_before_new_stiffness(rig):
    """A goal's target came only after the arm reported every tendon released (< 0.5 mm)."""
    g = GOALS_MM[0]
    rig['tn'].spin_for(0.5)
    n_before = len(rig['targets'])
    t0 = _send(rig, g)
    assert rig['tn'].spin_until(lambda: len(rig['targets']) > n_before, 60)
    t_target = rig['targets'].times[-1]
    rig['tn'].spin_for(0.3)
    # messages on different topics may arrive out of order: allow 0.2 s of delivery skew
    seen = [j for j, t in zip(rig['joints'].msgs, rig['joints'].times)
            if t0 <= t <= t_target + 0.2]
    assert any(np.all(_measured_tendons_mm(j) < 0.5) for j in seen), 'never seen released'
    cmds = [c for c, t in zip(rig['cmds'].msgs, rig['cmds'].times)
            if t0 <= t <= t_target + 0.2]
    assert any(np.allclose(c.data, 0.0) for c in cmds)       # commanded to 0 around it
    _wait_status(rig, g, ('done',), t0, timeout=120)


def test_infeasible_goal_is_refused_and_the_arm_left_as_it_is(rig):
    """A goal outside the workspace is refused at once (issue 23: no 10 s of planning first)."""
    n_targets = len(rig['targets'])
    rig['tn'].spin_for(0.5)
    before = _measured_tendons_mm(rig['joints'].last)
    t0 = _send(rig, FAR_MM)
    ref = _wait_status(rig, FAR_MM, ('refused',), t0, timeout=60)
    t_ref = time.monotonic()
    assert _of(rig, FAR_MM, t0) == ['refused']                  # nothing was planned
    assert ref['reason'] == 'outside_workspace' and ref['in_goal_region'] is False
    assert t_ref - t0 < 3.0, f'refused after {t_ref - t0:.1f} s'
    assert np.all(np.isfinite(ref['closest_tip_mm']))
    assert ref['closest_distance_mm'] > 50.0
    assert rig['procs'][2].wait_for_output('closest reachable point', 5, rig['tn'].executor)
    rig['tn'].spin_for(1.0)
    assert len(rig['targets']) == n_targets            # no new stiffness
    after = _measured_tendons_mm(rig['joints'].last)
    np.testing.assert_allclose(after, before, atol=1e-6)   # the arm did not move
    cmds = np.array([list(m.data) for m in rig['cmds'].since(t0)]) * 1e3
    if len(cmds):
        np.testing.assert_allclose(cmds, np.broadcast_to(cmds[0], cmds.shape), atol=1e-9)


def test_preempting_goal(rig):
    """B pre-empts A; A lies outside the goal region: warned at once, planned and driven."""
    a, b = [-74.0, 10.0, 52.0], GOALS_MM[0]
    t_a = _send(rig, a)
    plan_a = _wait_status(rig, a, ('planning',), t_a, timeout=30)
    assert plan_a['in_goal_region'] is False and 'outside the goal region' in plan_a['warning']
    _wait_status(rig, a, ('driving',), t_a, timeout=60)
    assert 'outside the goal region' in rig['procs'][2].output()
    rig['tn'].spin_for(0.5)                          # let it pull the tendons a bit
    t_b = _send(rig, b)
    done_b = _wait_status(rig, b, ('done',), t_b, timeout=120)
    assert _of(rig, a, t_a) == ['planning', 'releasing', 'heating', 'driving'], \
        _statuses(rig, t_a)                                                      # A never ended
    assert _of(rig, b, t_b) == ['planning', 'releasing', 'heating', 'driving', 'done']
    assert np.all(np.isfinite(done_b['final_tip_mm']))
    cmds = np.array([list(m.data) for m in rig['cmds'].since(t_a)]) * 1e3
    assert np.diff(cmds, axis=0).max() <= 5.0 + 1e-6


def test_same_goal_again_does_not_wait_for_a_readiness_drop(rig):
    """The same goal twice: the scheduler already meets the target and keeps readiness true."""
    g = GOALS_MM[0]
    t0 = _send(rig, g)
    _wait_status(rig, g, ('done',), t0, timeout=120)
    t1 = _send(rig, g)
    _wait_status(rig, g, ('done',), t1, timeout=120)
    assert _of(rig, g, t1) == ['planning', 'releasing', 'heating', 'driving', 'done']


def test_restart_is_refused_in_any_goal_mode(rig):
    """``~/restart`` would start no episode here: it says so instead of reporting success."""
    res = rig['tn'].call(Trigger, '/policy_node/restart', timeout=10)
    assert res is not None and res.success is False
    assert 'any-goal mode: send a goal on goal_pose' in res.message


def test_goal_parameter_at_run_time_goes_through_the_planner(rig):
    """``ros2 param set /policy_node goal`` is served like a /goal_pose goal, in the same order."""
    g = GOALS_MM[1]
    n_targets = len(rig['targets'])
    t0 = time.monotonic()
    res = rig['tn'].set_parameters('policy_node', {'goal': [v * 1e-3 for v in g]})
    assert res is not None and all(r.successful for r in res), res
    _wait_status(rig, g, ('done',), t0, timeout=120)
    assert _of(rig, g, t0) == ['planning', 'releasing', 'heating', 'driving', 'done']
    assert len(rig['targets']) == n_targets + 1          # the plan's stiffness was sent


def test_reset_mid_episode_ends_the_goal_aborted(rig):
    """The simulator's /reset while a goal is driven ends the goal, aborted.

    The outcome is terminal (aborted, reason given), /episode_done turns true within seconds,
    and no command is ever more than the 5 mm step limit from the command the arm applies.
    """
    tn = rig['tn']
    done = tn.collect(Bool, '/episode_done', qos=QOS_LATCHED, maxlen=100)
    js = tn.collect(JointState, '/joint_states', qos=qos_history(), maxlen=20000)
    cmds = tn.collect(Float64MultiArray, '/tendon_command', qos=qos_history(), maxlen=20000)
    tn.spin_for(0.5)
    g = GOALS_MM[1]
    t0 = _send(rig, g)
    _wait_status(rig, g, ('driving',), t0, timeout=90)
    assert tn.spin_until(lambda: len(js) and max(applied_mm(js.msgs[-1])) > 10.0, 30), \
        rig['procs'][2].output()[-3000:]
    assert _of(rig, g, t0)[-1] == 'driving'               # the episode is still running
    t_reset = time.monotonic()
    res = tn.call(Trigger, '/reset', timeout=10)
    assert res is not None and res.success
    out = _wait_status(rig, g, ('done',), t0, timeout=10)
    assert out['aborted'] is True and out['success'] is False, out
    assert 'arm state jumped' in out['reason'] or 'stiffness_ready' in out['reason'], out
    # (the latched /episode_done of the previous goal came before t_reset)
    assert tn.spin_until(lambda: any(m.data for m in done.since(t_reset)), 5)
    assert time.monotonic() - t_reset < 10.0
    tn.spin_for(1.0)
    assert max(applied_mm(js.msgs[-1])) <= 1e-6           # the outcome came after the release
    assert check_commands_follow_applied(cmds, js, t0) > 0


def test_bringup_goals(tmp_path):
    """origami-bringup --goals: a JSON line and an MCAP per goal with the single episode's fields.

    Issue 23: the goal as the README types it (``--goals "-45,-10,60"``); the episode ends on
    arrival and says how many steps it took; no heating to the checkpoint's fixed design first.
    """
    from rosbags.highlevel import AnyReader  # noqa: PLC0415 - only this test reads bags

    from ros_helpers import domain_id_for, ros_env  # noqa: PLC0415 - helpers of the ROS tests
    goal = ','.join(f'{v:g}' for v in GOALS_MM[1])
    p = subprocess.run([sys.executable, '-m', 'origami_ros.cli.bringup', '--goals', goal,
                        '--out', str(tmp_path), '--goal-timeout', '90'],
                       capture_output=True, text=True, timeout=400,
                       env=ros_env(domain_id_for('test_bringup_goals')))
    lines = [json.loads(x) for x in p.stdout.strip().splitlines()]
    assert len(lines) == 2, p.stdout + p.stderr[-2000:]
    first, summary = lines[0], lines[1]['summary']
    for k in ('goal_mm', 'feasible', 'in_goal_region', 'steps', 'done_reason', 'plan_s',
              'heating_s', 'episode_s', 'final_tip_mm', 'final_distance_mm', 'collided',
              'success', 'success_mm', 'recording', 'recorded_tip_poses', 'wall_s'):
        assert k in first, (k, first)
    assert first['feasible'] and first['in_goal_region'] is True
    assert first['plan_s'] > 0 and first['heating_s'] >= 0 and first['episode_s'] > 0
    assert 0 < first['steps'] <= 100
    if first['success']:        # reached: it ended there, not after 100 steps
        assert first['done_reason'] == 'arrived' and first['steps'] < 100, first
    assert summary['feasible'] == 1 and summary['reached'] == int(first['success'])
    assert p.returncode == (0 if first['success'] else 1)
    assert 'from design file' not in p.stderr          # heated once: to the plan's stiffness
    assert 'Traceback' not in p.stderr
    with AnyReader([Path(first['recording'])]) as r:
        topics = {c.topic for c in r.connections}
    assert {'/goal_pose', '/target_stiffness', '/vsj_heater_setpoints',
            '/vsj_temperature', '/tip_pose', '/joint_states', '/tendon_command'} <= topics
