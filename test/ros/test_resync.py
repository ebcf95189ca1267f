"""Safety through real processes: faults mid-episode.

``sim_node``, ``stiffness_scheduler`` and ``policy_node`` run as separate processes; the policy is
a scripted checkpoint (constant action: +5 mm on tendon 1, +2.5 mm on tendon 2 per step, no step
limit on the episode) so an episode pulls far. Mid-episode the test resets the arm, kills and
restarts the simulator, restarts the policy node, restarts the scheduler (with and without a
reset). Throughout, every ``/tendon_command`` must lie within the 5 mm step limit of a command the
arm had published as applied (``tendon_<k>_command`` in ``/joint_states``) shortly before it, by
DDS source timestamps, with deep subscription histories (``ros_helpers.qos_history``) so that
no state is missed; the arm's applied command itself never jumps (but to 0 on a reset:
``sim_node`` runs with its ``max_command_step`` guard, which must then refuse nothing but a
command in flight across a ``/reset``); the policy ends the episode (reason on
``/policy_node/status``) or, restarted itself, releases the tendons before a new episode; a
restarted scheduler whose joints meet the target never drops readiness; an arm guard tighter
than the policy's step (set at run time) ends the episode in a defined state
(``command_unapplied``, after one re-send) and the policy holds. The last test checks the two
checks themselves on made-up streams.

DDS matches each of the test's subscriptions with each publisher on its own, and under load a
match can come seconds late (docs/decisions.md, "The ROS tests judge by source
timestamps"): the simulator starts, and the test receives its states, before anything commands
the arm, so that every command the test sees has the states it was sent on; and what a
restarted policy sent is read from its own debug log (numbered commands), not only from what
the test's subscription received once matched.
"""
from __future__ import annotations

import math
import signal
import time

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import Trigger

from origami_ros.nodes.common import QOS_LATCHED

from ros_helpers import (
    Collector,
    check_arm_never_jumps,
    check_commands_follow_applied,
    logged_commands,
    qos_history,
    scripted_checkpoint,
    small_checkpoint,
)

STEP = 0.005                  # m, the step limit
EPS = 1e-9
# the arm's own step guard on (as config/nodes.yaml has it): the test checks the policy's commands
# themselves as well, so the guard cannot hide a policy that sends a jump
# the arm has the checkpoint's task (one_obstacle), as in bringup: its /scene is then the walls
# the policy already knows, and a different scene would end the running episode (docs/scenes.md)
SIM = {'tau': 0.1, 'marker_rate_hz': 0.0, 'warn_period': 5.0, 'max_command_step': STEP,
       'task': 'one_obstacle'}
REFUSED = 'refused: more than max_command_step'
SCHED = {'target_stiffness': [1.0], 'settle_time': 0.5}
UNAPPLIED_S = 1.0             # s, the policy's unapplied_timeout (as config/nodes.yaml)


def _applied(js: JointState) -> np.ndarray:
    idx = {n: i for i, n in enumerate(js.name)}
    return np.array([js.position[idx[f'tendon_{k}_command']] for k in (1, 2, 3)])


@pytest.fixture(scope='module')
def rig(module_process, test_node, tmp_path_factory):
    ckpt = scripted_checkpoint(small_checkpoint(), tmp_path_factory.mktemp('ck') / 'scripted',
                               [1.0, 0.5, 0.0])
    # command_guard off: the scripted pulls must go far (the guard would hold them at the
    # one_obstacle wall); the guard's commands lie between the last command and the policy's,
    # so the step rule checked here holds with it too (test_safety_shield.py)
    policy = {'checkpoint': str(ckpt), 'rate_hz': 20.0, 'max_steps': -1,
              'arrival_hold_steps': 0,     # the scripted pulls never stop on their own
              'stop_on_collision': False, 'warn_period': 5.0, 'command_guard': False,
              'unapplied_timeout': UNAPPLIED_S}
    tn = test_node

    def start(target, **kw):
        # UDP only: this module kills a scheduler with SIGKILL and starts another. Over Fast
        # DDS's shared-memory transport a subscriber restarted after a SIGKILL can match and
        # yet receive nothing (eProsima/Fast-DDS#5053, #5469; met once in a full run: the new
        # scheduler saw no joint_states for minutes). docs/deployment.md says the same.
        kw['env'] = {'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4', **kw.get('env', {})}
        return module_process(target, **kw)

    r = dict(tn=tn, start=start, policy_params=policy,
             cmds=tn.collect(Float64MultiArray, '/tendon_command', qos=qos_history(),
                             maxlen=50000),
             js=tn.collect(JointState, '/joint_states', qos=qos_history(), maxlen=50000),
             done=tn.collect(Bool, '/episode_done', qos=QOS_LATCHED),
             status=tn.collect(String, '/policy_node/status', qos=QOS_LATCHED, maxlen=500),
             ready=tn.collect(Bool, '/stiffness_ready', qos=QOS_LATCHED, maxlen=500))
    r['sim'] = start('origami_ros.nodes.sim_node', params=SIM)
    # the arm's states reach the test before anything commands the arm (module docstring)
    assert tn.spin_until(lambda: len(r['js']) > 0, 120), r['sim'].output()[-2500:]
    r['sched'] = start('origami_ros.nodes.stiffness_scheduler', params=SCHED)
    r['policy'] = start('origami_ros.nodes.policy_node', params=policy)
    ok = tn.spin_until(lambda: r['ready'].last is not None and r['ready'].last.data and
                       r['status'].last is not None and r['status'].last.data == 'running' and
                       len(r['cmds']) > 0, 120)
    assert ok, _logs(r)
    return r


def _logs(r) -> str:
    return '\n'.join(f'--- {k}\n{r[k].output()[-2500:]}' for k in ('sim', 'sched', 'policy'))


def _pulled(r, gid=None) -> float:
    """The largest applied command (m) of the latest state (of publisher ``gid`` if given)."""
    js = r['js']
    for m, g in zip(reversed(js.msgs), reversed(js.gids)):
        if gid is None or g == gid:
            return float(np.max(_applied(m)))
    return math.nan


def _new_episode(r, pulled: float = 0.04) -> None:
    """A running episode that has pulled at least ``pulled`` m."""
    tn = r['tn']
    assert tn.spin_until(lambda: r['ready'].last.data is True, 60), _logs(r)
    res = tn.call(Trigger, '/policy_node/restart', timeout=20)
    assert res is not None and res.success, _logs(r)
    # (a loaded arm is released first: only then does the episode run)
    assert tn.spin_until(lambda: r['done'].last.data is False and
                         r['status'].last.data == 'running' and _pulled(r) >= pulled, 30), \
        _logs(r)


def _check_commands(r, t0: float) -> int:
    """Check every command received since ``t0`` against the applied command it was sent on.

    See :func:`ros_helpers.check_commands_follow_applied`; also checks what the arm did
    (:func:`ros_helpers.check_arm_never_jumps`: its applied command never jumped, but to 0 on a
    reset). Returns how many commands were checked.
    """
    check_arm_never_jumps(r['js'], t0, STEP * 1e3)
    return check_commands_follow_applied(r['cmds'], r['js'], t0, STEP * 1e3)


def _ended(r, t0: float, timeout: float = 20.0) -> str:
    tn = r['tn']
    ok = tn.spin_until(lambda: r['done'].last.data is True and r['status'].last.data
                       .startswith('done'), timeout)
    assert ok, (r['status'].last, _logs(r))
    return r['status'].last.data


def test_reset_mid_episode_ends_it_without_a_jump(rig):
    tn = rig['tn']
    _new_episode(rig)
    t0 = time.monotonic()
    assert tn.call(Trigger, '/reset').success
    reason = _ended(rig, t0)
    assert 'arm state jumped' in reason or 'stiffness_ready turned false' in reason, reason
    tn.spin_for(1.0)
    assert _check_commands(rig, t0 - 2.0) > 0
    assert _pulled(rig) <= STEP + EPS       # at most one in-flight command after the reset


def test_simulator_killed_and_restarted_mid_episode(rig):
    tn = rig['tn']
    _new_episode(rig)
    t0 = time.monotonic()
    rig['sim'].proc.kill()                  # a crash: no clean shutdown
    rig['sim'].wait(10)
    tn.spin_for(1.0)
    old = set(rig['js'].gids)
    rig['sim'] = rig['start']('origami_ros.nodes.sim_node', params=SIM)
    reason = _ended(rig, t0, 60)
    assert 'arm state jumped' in reason or 'stiffness_ready turned false' in reason, reason
    # the new simulator's own states (the test may still hold the old one's last: not those)
    assert tn.spin_until(lambda: set(rig['js'].gids) - old, 30), _logs(rig)
    new = next(iter(set(rig['js'].gids) - old))
    tn.spin_for(1.0)
    assert _check_commands(rig, t0 - 2.0) > 0
    assert _pulled(rig, new) == 0.0, 'a command reached the restarted simulator'
    assert REFUSED not in rig['sim'].output(), rig['sim'].output()[-2500:]


def test_policy_restarted_mid_episode_releases_before_a_new_episode(rig):
    tn = rig['tn']
    _new_episode(rig, pulled=0.05)
    assert rig['policy'].stop() == 0
    tn.spin_for(0.5)               # the states queued while the test waited for the exit
    t0 = time.monotonic()
    loaded = _pulled(rig)
    # its debug log numbers every command it publishes: what it sent, including what it sent
    # before DDS matched its publisher with the test's subscription (module docstring)
    rig['policy'] = rig['start']('origami_ros.nodes.policy_node', params=rig['policy_params'],
                                 log_level='policy_node:=debug')
    ok = tn.spin_until(lambda: rig['status'].last.data == 'running' and
                       len(rig['cmds'].since(t0)) > 15 and
                       len(logged_commands(rig['policy'].output())) > 15, 90)
    assert ok, _logs(rig)
    n = _check_commands(rig, t0)
    sent = [np.asarray(c) for c in logged_commands(rig['policy'].output())]
    got = [np.asarray(m.data) for m in rig['cmds'].since(t0)]
    # the test received what the policy sent from some command on (reliable, in order)
    skip = next((k for k in range(len(sent))
                 if all(np.array_equal(a, b) for a, b in zip(sent[k:], got))), None)
    assert skip is not None and len(sent) - skip > 10, (sent[:5], got[:5])
    releasing = sent[:int(loaded / STEP) + 1]
    assert releasing[0][0] == pytest.approx(loaded - STEP, abs=1e-9), (loaded, sent[:3], skip)
    zero = next(i for i, c in enumerate(sent) if np.all(c == 0.0))
    assert all(np.all(b <= a + EPS) and np.all(a - b <= STEP + EPS)
               for a, b in zip(sent[:zero], sent[1:zero + 1])), sent[:zero + 1]
    # then the episode from D = 0 (a release command repeats while its state is on its way)
    first = next(c for c in sent[zero:] if np.any(c > 0.0))
    np.testing.assert_allclose(first, [STEP, STEP / 2, 0.0], atol=1e-12)
    assert n > 15
    # what the arm received of it: nothing refused, so no command jumped from its applied one
    assert REFUSED not in rig['sim'].output(), rig['sim'].output()[-2500:]


def test_scheduler_restarted_mid_episode_keeps_readiness(rig):
    tn = rig['tn']
    _new_episode(rig)
    n_cmd = len(rig['cmds'])
    rig['sched'].proc.kill()
    rig['sched'].wait(10)
    t0 = time.monotonic()
    rig['sched'] = rig['start']('origami_ros.nodes.stiffness_scheduler', params=SCHED)
    assert rig['sched'].wait_for_output('already meet the target', 60, tn.executor), \
        rig['sched'].output()
    tn.spin_for(2.0)
    assert [m.data for m in rig['ready'].since(t0)] in ([], [True]), rig['sched'].output()
    assert rig['done'].last.data is False and rig['status'].last.data == 'running'
    assert len(rig['cmds']) > n_cmd + 10            # the episode went on
    assert _check_commands(rig, t0) > 0
    assert REFUSED not in rig['sim'].output(), rig['sim'].output()[-2500:]


def test_scheduler_restarted_and_arm_reset(rig):
    tn = rig['tn']
    _new_episode(rig)
    rig['sched'].send_signal(signal.SIGTERM)
    assert rig['sched'].wait(10) == 0
    t0 = time.monotonic()
    assert tn.call(Trigger, '/reset').success
    rig['sched'] = rig['start']('origami_ros.nodes.stiffness_scheduler', params=SCHED)
    reason = _ended(rig, t0, 30)
    assert 'arm state jumped' in reason or 'stiffness_ready turned false' in reason, reason
    # the restarted scheduler heats the (released) joints again and reports ready, itself: the
    # test's latest may still be the old scheduler's true (the new one's false at its start
    # never reaches the test if DDS matched them only after its true)
    assert tn.spin_until(lambda: any(m.data for m in rig['ready'].since(t0)) and
                         rig['ready'].last.data is True, 60), rig['sched'].output()
    assert _check_commands(rig, t0 - 2.0) > 0
    for k in ('sim', 'sched', 'policy'):
        assert rig[k].alive(), _logs(rig)


def test_an_arm_guard_below_the_step_limit_ends_the_episode_and_the_policy_holds(rig):
    """What ``check_cross_node`` refuses at start-up, set at run time (``ros2 param set``).

    ``sim_node``'s ``max_command_step`` 3 mm under the policy's 5 mm steps: the arm refuses them
    and keeps its applied command. The policy computes nothing from a state its command did not
    produce, warns that the arm is not applying its commands, re-sends the refused command once
    after ``unapplied_timeout`` and, refused again, ends the episode ``unapplied_timeout`` later
    (``/episode_done`` true, ``done: command_unapplied`` on its status) and holds: nothing is
    published after that, the arm stays where it is, every node lives on; with the guard back at
    the step limit, ``~/restart`` starts the next episode normally (releasing the loaded arm
    first). Last of the real-process tests: the simulator's log then holds refusals.

    (A restarted scheduler's readiness can reach the policy late, DDS matching, and end this
    episode before: then the policy's release steps are refused the same way and end it so.)
    """
    tn = rig['tn']
    _new_episode(rig)
    t_set = time.monotonic()
    res = tn.set_parameters('sim_node', {'max_command_step': 0.003})
    assert res is not None and all(r.successful for r in res), res
    assert rig['policy'].wait_for_output('has not applied our last command', 20, tn.executor), \
        _logs(rig)
    assert REFUSED in rig['sim'].output(), rig['sim'].output()[-2500:]
    # the defined end, after one re-send: within two timeouts (and some slack for the load)
    status = rig['status']
    assert tn.spin_until(lambda: rig['done'].last.data is True and
                         status.last.data.startswith('done: command_unapplied'),
                         2 * UNAPPLIED_S + 10), (status.last, _logs(rig))
    k_end = next(k for k, m in enumerate(status.msgs)
                 if m.data.startswith('done: command_unapplied'))
    t_end, src_end = status.times[k_end], status.sources[k_end]
    assert 2 * UNAPPLIED_S - 0.3 <= t_end - t_set <= 2 * UNAPPLIED_S + 3.0, \
        (t_end - t_set, _logs(rig))
    assert 're-sending it once' in rig['policy'].output(), rig['policy'].output()[-2500:]
    # holding: the arm applies nothing new and nothing more is published after the end (by DDS
    # source timestamps: a command sent before it may be delivered after the status)
    held = _pulled(rig)
    tn.spin_for(2 * UNAPPLIED_S)
    assert _pulled(rig) == held
    after = [np.asarray(m.data) for m, ts in zip(rig['cmds'].msgs, rig['cmds'].sources)
             if ts > src_end]
    assert after == [], after
    assert _check_commands(rig, t_set - 1.0) > 0     # all within the step of the arm's state
    assert rig['done'].last.data is True and status.last.data.startswith('done')
    for k in ('sim', 'sched', 'policy'):
        assert rig[k].alive(), _logs(rig)
    # the next episode starts the usual way once the arm applies commands again
    res = tn.set_parameters('sim_node', {'max_command_step': STEP})
    assert res is not None and all(r.successful for r in res), res
    n_refused = rig['sim'].output().count(REFUSED)
    t_next = time.monotonic()
    _new_episode(rig)
    assert _check_commands(rig, t_next) > 0
    assert rig['sim'].output().count(REFUSED) == n_refused, rig['sim'].output()[-2500:]


def _stream(events):
    """Collectors ``(commands, states)`` from events ``(source_s, 'cmd' | 'js', mm, gid)``."""
    js, cmds = Collector(), Collector()
    for ts, kind, mm, gid in events:
        info = {'source_timestamp': int(ts * 1e9), 'publisher_gid': {'data': gid}}
        if kind == 'js':
            m = JointState(name=[f'tendon_{k}_command' for k in (1, 2, 3)],
                           position=[v * 1e-3 for v in mm])
            js(m, info)
        else:
            cmds(Float64MultiArray(data=[v * 1e-3 for v in mm]), info)
    return cmds, js


def test_the_checks_catch_what_they_are_for():
    """The two checks above, on made-up streams: they pass what is allowed, fail what is not."""
    a, b = b'sim1', b'sim2'
    ok = [(1.00, 'js', [50, 0, 0], a), (1.02, 'js', [50, 0, 0], a),
          (1.03, 'cmd', [55, 0, 0], b''),                  # 5 mm from the latest
          (1.035, 'js', [55, 0, 0], a),
          (1.04, 'js', [0, 0, 0], a),                       # a reset ...
          (1.041, 'cmd', [60, 0, 0], b''),                  # ... and a command sent before it
          (1.06, 'js', [0, 0, 0], a), (1.07, 'cmd', [0, 0, 0], b'')]
    cmds, js = _stream(ok)
    assert check_commands_follow_applied(cmds, js, 0.0, 5.0) == 3
    assert check_arm_never_jumps(js, 0.0, 5.0) == 2
    bad_step = ok + [(1.08, 'cmd', [6, 0, 0], b'')]
    with pytest.raises(AssertionError, match='more than 5.0 mm'):
        check_commands_follow_applied(*_stream(bad_step), 0.0, 5.0)
    # the state before the reset is no excuse 0.7 s later
    late = ok + [(1.7, 'js', [0, 0, 0], a), (1.74, 'cmd', [60, 0, 0], b'')]
    with pytest.raises(AssertionError, match='more than 5.0 mm'):
        check_commands_follow_applied(*_stream(late), 0.0, 5.0)
    # a held command sent to a restarted simulator before its first state
    held = ok + [(3.0, 'cmd', [0, 0, 0], b''), (3.5, 'js', [0, 0, 0], b)]
    with pytest.raises(AssertionError, match='without a /joint_states'):
        check_commands_follow_applied(*_stream(held), 0.0, 5.0)
    # a command older than every state collected cannot be judged: it fails as a set-up error
    # (the test's state subscription matched late), never passes
    early = [(0.9, 'cmd', [125, 62.5, 0], b'')] + ok
    with pytest.raises(AssertionError, match='matched late'):
        check_commands_follow_applied(*_stream(early), 0.0, 5.0)
    with pytest.raises(AssertionError, match='none collected'):
        check_commands_follow_applied(*_stream([(0.9, 'cmd', [5, 0, 0], b'')]), 0.0, 5.0)
    # the arm itself jumped (but a restarted simulator starting at 0 is no jump)
    jumped = ok + [(1.1, 'js', [60, 0, 0], a)]
    with pytest.raises(AssertionError, match='the arm jumped'):
        check_arm_never_jumps(_stream(jumped)[1], 0.0, 5.0)
    assert check_arm_never_jumps(_stream(ok + [(2.0, 'js', [0, 0, 0], b)])[1], 0.0, 5.0) == 2
    # the restarted policy's log: its commands in order, and a lost line is noticed
    log = ('[DEBUG] [policy_node]: tendon_command #1: [0.045, 0.02, 0.0] m\n[INFO] x\n'
           '[DEBUG] [policy_node]: tendon_command #2: [0.04, 0.015, 0.0] m\n')
    assert logged_commands(log) == [[0.045, 0.02, 0.0], [0.04, 0.015, 0.0]]
    with pytest.raises(AssertionError, match='not 1, 2'):
        logged_commands(log.replace('#1', '#3'))
