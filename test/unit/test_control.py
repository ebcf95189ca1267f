"""origami_ros.control without ROS: observation assembly, clamping, staleness, the step logic."""
import math

import numpy as np
import pytest

from origami_ros.control.design_file import check_checkpoint_arm
from origami_ros.control.goal_flow import GoalFlow
from origami_ros.control.input_tracker import InputTracker
from origami_ros.control.joint_state import (
    chords_from_angles,
    parse_applied_command,
    parse_joint_states,
    tendon_state,
)
from origami_ros.control.policy_controller import Phase, PolicyController
from origami_ros.control.resync import UNAPPLIED_STATES, clamp_command, measured_rule
from origami_ros.control.stiffness_gate import StiffnessGate
from origami_ros.envs.tasks import build_observation, observation_size
from origami_ros.model.params import ModelParams
from origami_ros.sim.thermal import ThermalParams, temperature_for_stiffness

N = 5
B_INI = ModelParams.from_config().b_ini


def _names(n=N):
    return [f'tendon_{k}' for k in (1, 2, 3)] + [f'vsj_{j}_{k}' for j in range(1, n + 1)
                                                for k in (1, 2, 3)]


def test_chords_invert_the_fold_angle():
    b = np.array([[B_INI, 30.0, 10.0]])
    gamma = 2 * np.arccos(b / B_INI)                  # the model's definition
    np.testing.assert_allclose(chords_from_angles(gamma, B_INI), b, rtol=0, atol=1e-12)


def test_parse_joint_states_matches_by_name():
    names = _names()
    pos = [0.01, 0.02, 0.03] + [0.1 * i for i in range(3 * N)]
    order = np.random.default_rng(0).permutation(len(names))
    d, g = parse_joint_states([names[i] for i in order], [pos[i] for i in order], N)
    np.testing.assert_allclose(d, [0.01, 0.02, 0.03])
    np.testing.assert_allclose(g.reshape(-1), [0.1 * i for i in range(3 * N)])


@pytest.mark.parametrize('names,pos,what', [
    (_names()[1:], [0.0] * (2 + 3 * N), 'tendon_1'),
    (_names(4), [0.0] * (3 + 12), 'another arm'),
    (_names(), [0.0] * 5, 'positions'),
    (_names(), [math.nan] + [0.0] * (2 + 3 * N), 'NaN'),
    (_names(), [0.0] * 3 + [4.0] + [0.0] * (3 * N - 1), 'outside'),
])
def test_parse_joint_states_rejects(names, pos, what):
    with pytest.raises(ValueError, match=what):
        parse_joint_states(names, pos, N)


def test_clamp_command():
    prev = np.array([10.0, 0.0, 169.0])
    out, what = clamp_command([20.0, -3.0, 171.0], prev, 5.0, 170.0)
    np.testing.assert_allclose(out, [15.0, 0.0, 170.0])
    assert what == 'step,range'
    out, what = clamp_command([11.0, 1.0, 168.0], prev, 5.0, 170.0)
    assert what == '' and np.allclose(out, [11.0, 1.0, 168.0])
    out, what = clamp_command([np.nan, 1.0, 1.0], prev, 5.0, 170.0)
    assert out[0] == 10.0 and 'nan' in what


def test_input_tracker_staleness():
    tr = InputTracker(['a', 'b'])
    assert tr.stale(0.0, 1.0) == ['a never received', 'b never received']
    tr.update('a', 1, 10.0)
    tr.update('b', 2, 10.5)
    assert tr.stale(11.2, 1.0) == ['a is 1.20 s old']
    snap = tr.snapshot()
    tr.update('a', 3, 11.0)
    assert tr.updates_since(snap, ['a', 'b']) == 0
    tr.update('b', 3, 11.0)
    assert tr.updates_since(snap, ['a', 'b']) == 1


def _controller(actions, **kw):
    it = iter(actions)
    c = PolicyController(act=lambda obs: next(it), build_obs=build_observation, n_modules=N,
                         goal_mm=[-50.0, 0.0, 50.0], b_ini=B_INI, **kw)
    return c


def _feed(c, t, times=1, applied=None):
    """States of an arm that applied the controller's last command (or ``applied``, mm)."""
    for _ in range(times):
        c.set_applied(c.d_cmd if applied is None else applied, t)
        c.set_joint_states(np.zeros((N, 3)), t)
        c.set_stiffness(np.full(3 * N, 1.0), t)
        c.set_tip([0.0, 0.0, 189.0], t)


def test_controller_waits_for_ready_then_steps_like_the_environment():
    c = _controller([np.array([1.0, -1.0, 0.2])] * 3, max_steps=3)
    _feed(c, 0.0)
    assert c.tick(0.1, ready=False).kind == 'wait_ready'
    d = c.tick(0.1, ready=True)
    assert d.kind == 'command'
    np.testing.assert_allclose(d.command_mm, [5.0, 0.0, 1.0])   # D += 5 a, clamped at 0
    obs = c.last_obs
    assert obs.shape == (observation_size(N),) and obs.dtype == np.float32
    np.testing.assert_allclose(obs[:3], 0.0)                      # D before the step
    np.testing.assert_allclose(obs[3 + 3 * N:3 + 6 * N], B_INI, rtol=1e-6)  # straight chords
    np.testing.assert_allclose(obs[-6:], [-50, 0, 50, 0, 0, 189])
    # the next step waits for two fresh states after the command
    _feed(c, 0.15)
    assert c.tick(0.2, True).kind == 'wait_state'
    _feed(c, 0.18)
    d = c.tick(0.2, True)
    assert d.kind == 'command'
    np.testing.assert_allclose(d.command_mm, [10.0, 0.0, 2.0])
    np.testing.assert_allclose(c.last_obs[:3], [5.0, 0.0, 1.0])  # the commanded D is observed
    _feed(c, 0.25, 2)
    assert c.tick(0.3, True).kind == 'command' and c.done and c.done_reason == 'max_steps'
    assert c.tick(0.4, True).kind == 'done'


def test_controller_holds_on_stale_inputs_and_clamps_to_the_step_limit():
    c = _controller([np.array([1.0, 1.0, 1.0])] * 5, step_limit_mm=0.5, d_max_mm=0.8,
                    input_timeout=0.5, wait_updates=0)
    _feed(c, 0.0)
    d = c.tick(0.1, True)
    assert d.kind == 'command' and 'step' in d.clamped
    np.testing.assert_allclose(d.command_mm, 0.5)
    _feed(c, 0.15)
    d = c.tick(0.2, True)
    np.testing.assert_allclose(d.command_mm, 0.8)
    assert 'range' in d.clamped
    d = c.tick(1.0, True)                                          # inputs 1 s old
    assert d.kind == 'hold' and 'joint_states is 0.85 s old' in d.reason
    assert d.command_mm is None                                    # nothing unchecked is sent
    assert c.steps == 2


def test_controller_stops_on_collision():
    c = _controller([np.array([1.0, 0.0, 0.0])] * 5, wait_updates=1)
    _feed(c, 0.0)
    assert c.tick(0.1, True).kind == 'command'
    _feed(c, 0.12)
    c.set_collision(True, 0.12)
    d = c.tick(0.2, True)
    assert d.kind == 'done' and c.done_reason == 'collision' and c.steps == 1


def test_checkpoint_arm_check():
    design = {'n_modules': 5, 'obs_size': observation_size(5), 'stiffness': [1.0] * 15,
              'task': 'one_obstacle'}
    check_checkpoint_arm(design, 5, observation_size(5))
    with pytest.raises(ValueError, match='trained for a 5-module arm.*n_modules = 4'):
        check_checkpoint_arm(design, 4, observation_size(4))


# ------------------------------------------------------------------------------------------
# the re-synchronisation rule
# ------------------------------------------------------------------------------------------

def _run(c, t, ready=True, applied=None, n=1):
    """``n`` ticks, each after two fresh states of an arm that applies what it is told."""
    out = []
    for _ in range(n):
        _feed(c, t, 2, applied)
        out.append(c.tick(t + 0.01, ready))
        t += 0.1
    return out, t


def _follow_release(c, t, seen):
    """Tick a releasing controller on an arm that applies each command, until it is done.

    Every release command must be within 5 mm of the one before. Returns all commands,
    ``seen`` first.
    """
    while c.phase == Phase.RELEASING:
        d = _run(c, t, applied=seen[-1])[0][0]
        t += 0.1
        if d.command_mm is not None:
            assert np.all(np.abs(d.command_mm - seen[-1]) <= 5.0 + 1e-12)
            seen.append(d.command_mm)
    return seen


def test_a_jump_of_the_arm_ends_the_episode_and_releases_within_the_step_limit():
    c = _controller([np.array([1.0, 0.5, 0.0])] * 100, max_steps=0)
    ds, t = _run(c, 0.0, n=20)
    assert all(d.kind == 'command' for d in ds) and c.phase == Phase.RUNNING
    np.testing.assert_allclose(c.d_cmd, [100.0, 50.0, 0.0])
    # the arm was reset: it now applies 0; nothing may be sent further than 5 mm from 0
    ds, t = _run(c, t, applied=[0.0, 0.0, 0.0], n=3)
    assert c.done and 'arm state jumped' in c.done_reason and c.phase == Phase.DONE
    assert all(d.command_mm is None for d in ds)
    # jumped to a loaded state (another publisher): released 5 mm per step from there
    c2 = _controller([np.array([1.0, 0.0, 0.0])] * 100, max_steps=0)
    _run(c2, 0.0, n=4)
    _feed(c2, 0.9, 1)                                 # the arm applied our last command, then
    applied = np.array([12.0, 30.0, 0.0])
    ds, t = _run(c2, 1.0, applied=applied, n=1)
    assert ds[0].kind == 'release' and 'arm state jumped' in c2.done_reason
    np.testing.assert_allclose(ds[0].command_mm, [7.0, 25.0, 0.0])
    seen = _follow_release(c2, t, [ds[0].command_mm])
    assert c2.phase == Phase.DONE and np.all(seen[-1] == 0.0) and len(seen) == 6


def test_a_transient_jump_ends_the_episode_although_the_arm_returned():
    """A ``/reset`` followed by a command that was already in flight.

    The arm reports 0 (reset), then the in-flight command brings it back to our last command;
    the latest state alone looks normal. The episode must still end, and nothing further may be
    computed from the state before the jump: the next command is a release within the step
    limit of what the arm applies now.
    """
    c = _controller([np.array([1.0, 0.5, 0.0])] * 100, max_steps=0)
    ds, t = _run(c, 0.0, n=10)
    last = c.d_cmd.copy()
    np.testing.assert_allclose(last, [50.0, 25.0, 0.0])
    _feed(c, t, 1, applied=[0.0, 0.0, 0.0])          # the reset
    _feed(c, t + 0.02, 2, applied=last)               # the in-flight command reached the arm
    d = c.tick(t + 0.05, True)
    assert c.done and 'arm state jumped' in c.done_reason, (d, c.done_reason)
    assert '[0.0, 0.0, 0.0]' in c.done_reason        # the state that jumped is named
    assert d.kind == 'release'
    np.testing.assert_allclose(d.command_mm, last - [5.0, 5.0, 0.0])


def test_a_release_stays_within_the_step_limit_of_a_command_still_in_flight():
    """Readiness lost just after a command: the arm may still show the previous one.

    The release must be within the step limit of both (whichever the arm holds when it
    arrives); releasing 5 mm below the state shown would be 10 mm below the command in flight.
    """
    c = _controller([np.array([1.0, 0.5, 0.0])] * 100, max_steps=0)
    ds, t = _run(c, 0.0, n=8)
    last = ds[-1].command_mm
    np.testing.assert_allclose(last, [40.0, 20.0, 0.0])
    _feed(c, t, 1, applied=[35.0, 17.5, 0.0])         # a state sent before `last` arrived
    d = c.tick(t + 0.01, ready=False)
    assert d.kind == 'release' and 'stiffness_ready turned false' in c.done_reason
    for ref in (last, [35.0, 17.5, 0.0]):
        assert np.all(np.abs(d.command_mm - ref) <= 5.0 + 1e-12), (d.command_mm, ref)


def test_a_reset_arm_counts_as_released_only_after_our_last_command_could_arrive():
    """After a jump to 0, the last command (sent before the reset) may still reach the arm.

    The episode is not over until two states came after it; when it does arrive, the tendons
    are released from there, 5 mm per step.
    """
    c = _controller([np.array([1.0, 0.5, 0.0])] * 100, max_steps=0)
    ds, t = _run(c, 0.0, n=6)
    last = ds[-1].command_mm
    _feed(c, t, 1, applied=[0.0, 0.0, 0.0])           # the reset
    d = c.tick(t + 0.01, True)
    assert 'arm state jumped' in c.done_reason and d.command_mm is None
    assert c.phase == Phase.RELEASING                 # not yet done
    _feed(c, t + 0.02, 1, applied=last)               # the command in flight arrived
    d = c.tick(t + 0.03, True)
    assert d.kind == 'release'
    np.testing.assert_allclose(d.command_mm, last - [5.0, 5.0, 0.0])
    seen = _follow_release(c, t + 0.1, [last, d.command_mm])
    assert c.phase == Phase.DONE and np.all(seen[-1] == 0.0)


def test_an_arm_reset_while_releasing_does_not_stall_the_next_episode():
    """A controller releasing a loaded arm before its episode; the arm is reset meanwhile.

    Its last release command never reaches the arm (refused, or lost): the episode must still
    start from the released arm, after fresh states of it, and not wait for ever for states of
    that command.
    """
    c = _controller([np.array([1.0, 0.5, 0.0])] * 100, max_steps=0)
    d = _run(c, 0.0, applied=[40.0, 20.0, 0.0])[0][0]            # a restarted policy node
    assert d.kind == 'release'
    np.testing.assert_allclose(d.command_mm, [35.0, 15.0, 0.0])
    kinds = []
    t = 0.1
    for _ in range(6):                                 # the arm was reset: 0 from now on
        d = _run(c, t, applied=[0.0, 0.0, 0.0])[0][0]
        kinds.append(d.kind)
        t += 0.1
        if d.kind == 'command':
            break
    assert kinds[-1] == 'command', kinds
    np.testing.assert_allclose(d.command_mm, [5.0, 2.5, 0.0])    # the episode from D = 0


def test_after_a_simulator_restart_nothing_is_sent_until_its_states_arrive():
    """A simulator killed mid-episode and restarted (a new process: arm at 0, no memory).

    While its inputs are stale the controller sends nothing; the new arm's first states (the
    joint states before its tip, as they arrive over separate topics) end the episode, and
    nothing is ever commanded more than the step limit from what the new arm applies.
    """
    c = _controller([np.array([1.0, 0.5, 0.0])] * 100, max_steps=0, input_timeout=0.5)
    ds, t = _run(c, 0.0, n=8)
    assert ds[-1].kind == 'command'
    _feed(c, t, 1)                                    # one state of the last command, then dead
    for k in range(10):                               # killed: no states for 1 s
        d = c.tick(t + 0.1 * (k + 1), True)
        assert d.command_mm is None, d
    t += 1.5
    c.set_applied([0.0, 0.0, 0.0], t)                 # the new simulator's first joint_states
    c.set_joint_states(np.zeros((N, 3)), t)
    d = c.tick(t + 0.01, True)                        # its tip and stiffness are not fresh yet
    assert d.command_mm is None, d
    sent = []
    for k in range(5):
        _feed(c, t + 0.02 + 0.1 * k, applied=[0.0, 0.0, 0.0])
        d = c.tick(t + 0.03 + 0.1 * k, True)
        if d.command_mm is not None:
            sent.append(d.command_mm)
    assert c.done and 'arm state jumped' in c.done_reason and c.phase == Phase.DONE
    assert all(np.all(np.abs(s) <= 5.0 + 1e-12) for s in sent), sent


def test_an_episode_starts_from_released_tendons_and_ready_lost_releases():
    c = _controller([np.array([1.0, 1.0, 1.0])] * 100, max_steps=0)
    # a (re)started controller on a loaded arm releases first, even without readiness
    d = _run(c, 0.0, ready=False, applied=[8.0, 3.0, 0.0])[0][0]
    assert d.kind == 'release' and c.phase == Phase.RELEASING and not c.done
    np.testing.assert_allclose(d.command_mm, [3.0, 0.0, 0.0])
    d = _run(c, 0.2, ready=False, applied=[3.0, 0.0, 0.0])[0][0]
    np.testing.assert_allclose(d.command_mm, 0.0)
    d = _run(c, 0.4, ready=False, applied=[0.0, 0.0, 0.0])[0][0]
    assert d.kind == 'wait_ready' and c.phase == Phase.WAIT_READY
    ds, t = _run(c, 0.6, n=3)
    assert [d.kind for d in ds] == ['command'] * 3
    np.testing.assert_allclose(ds[0].command_mm, 5.0)               # the episode from D = 0
    ds, t = _run(c, t, ready=False, n=1)                             # readiness lost
    assert ds[0].kind == 'release' and 'stiffness_ready turned false' in c.done_reason
    np.testing.assert_allclose(ds[0].command_mm, 10.0)
    c.reset()
    assert c.phase == Phase.WAIT_READY and not c.done


def test_commands_stay_within_the_step_limit_of_the_applied_command():
    """Without waiting for the arm the command is clamped to applied +- step_limit.

    With wait_updates 0 the policy may step before the arm applied the last command ('measured').
    """
    c = _controller([np.array([1.0, 0.0, 0.0])] * 10, wait_updates=0, max_steps=0)
    _feed(c, 0.0)
    d1 = c.tick(0.05, True)
    d2 = c.tick(0.06, True)               # the arm still applies 0
    np.testing.assert_allclose(d1.command_mm, [5.0, 0.0, 0.0])
    np.testing.assert_allclose(d2.command_mm, [5.0, 0.0, 0.0])
    assert 'measured' in d2.clamped


def test_parse_applied_command_refuses_values_outside_the_range():
    names = [f'tendon_{k}_command' for k in (1, 2, 3)]
    np.testing.assert_allclose(parse_applied_command(names, [0.0, 0.17, 0.01], 0.17),
                               [0.0, 0.17, 0.01])
    with pytest.raises(ValueError, match=r'outside \[0, 0.1\].*tendon\(s\) \[2\]'):
        parse_applied_command(names, [0.0, 0.12, 0.01], 0.1)
    with pytest.raises(ValueError, match=r'tendon\(s\) \[1\]'):
        parse_applied_command(names, [-0.001, 0.0, 0.0])


def test_every_command_is_in_range_and_within_the_step_limit_of_any_applied_command():
    """Every command lies in [0, d_max] and within step_limit of the applied command.

    Random actions and random applied commands in [0, d_max] (an arm that may ignore us).
    """
    rng = np.random.default_rng(0)
    d_max, step = 20.0, 5.0
    c = _controller(list(rng.uniform(-1, 1, (400, 3))), wait_updates=0, max_steps=0,
                    d_max_mm=d_max, step_limit_mm=step, resync_tolerance_mm=1e9)
    n = 0
    for i in range(400):
        applied = rng.choice([0.0, d_max, rng.uniform(0, d_max)], size=3)
        _feed(c, 0.01 * i, applied=applied)
        d = c.tick(0.01 * i, True)
        if d.command_mm is None:
            continue
        n += 1
        assert np.all(d.command_mm >= 0.0) and np.all(d.command_mm <= d_max), d.command_mm
        assert np.all(np.abs(d.command_mm - applied) <= step + 1e-12), (d.command_mm, applied)
    assert n > 300
    # an applied command outside the range (what parse_applied_command refuses): the range wins
    c = _controller([np.array([1.0, -1.0, 0.0])], wait_updates=0, d_max_mm=d_max)
    _feed(c, 0.0, applied=[-8.0, 30.0, 3.0])
    d = c.tick(0.0, True)
    assert np.all(d.command_mm >= 0.0) and np.all(d.command_mm <= d_max), d.command_mm


def test_goal_flow_planner_failure_restores_the_flow():
    class Plan:
        feasible, stiffness = True, np.ones(15)
    f = GoalFlow()
    g1 = f.new_goal([1.0, 2.0, 3.0])
    assert f.planned(g1, Plan()) == 'accepted' and f.phase == 'releasing'
    g2 = f.new_goal([4.0, 5.0, 6.0])
    assert not f.failed(g2 - 1)                     # an older goal's failure: ignored
    assert f.phase == 'planning'
    assert f.failed(g2)
    assert f.phase == 'releasing' and np.allclose(f.goal_mm, [1.0, 2.0, 3.0])
    assert not f.failed(g2)                          # once only


def test_goal_flow_records_what_the_node_publishes():
    """The /goal_status records and the outcome of an any-goal episode, without ROS."""
    class Plan:
        feasible, stiffness, solve_s = True, np.full(15, 1.23456), 0.4567
        closest_tip, final_distance_mm = np.array([1.0, 2.0, 3.0]), 0.5
        stats, rated_robust = {'scenario_score': 0.6254}, False
    f = GoalFlow()
    gid = f.new_goal([10.0, 0.0, 50.0])
    rec = f.status('planning')
    assert rec == {'goal_id': gid, 'status': 'planning', 'goal_mm': [10.0, 0.0, 50.0]}
    assert f.planned(gid, Plan()) == 'accepted'
    assert f.planned_fields('accepted', Plan()) == {'plan_s': 0.457, 'stiffness': [1.2346] * 15,
                                                    'scenario_score': 0.625,
                                                    'rated_robust': False}
    assert f.planned_fields('refused', Plan())['closest_tip_mm'] == [1.0, 2.0, 3.0]
    assert f.target_met(np.full(15, 1.25), 0.02) and not f.target_met(np.full(15, 1.3), 0.02)
    assert not f.target_met(None, 0.02)
    # a completed episode waits for the last state (or a timeout); an aborted one does not
    assert not f.outcome_due('max_steps', False, 0.1, 0.5)
    assert f.outcome_due('max_steps', True, 0.1, 0.5) and f.outcome_due('collision', False,
                                                                          0.6, 0.5)
    assert f.outcome_due('arm state jumped (...)', False, 0.0, 0.5)
    f.phase = 'driving'
    out = f.outcome([12.0, 0.0, 50.0], 'max_steps', False, 100, 3.0)
    assert f.phase == 'done' and f.status('done', **out)['goal_mm'] == [10.0, 0.0, 50.0]
    assert out['final_distance_mm'] == 2.0 and out['success'] and not out['aborted']
    assert not f.outcome([12.0, 0.0, 50.0], 'collision', True, 5, 3.0)['success']
    ab = f.outcome([10.0, 0.0, 50.0], 'stiffness_ready turned false', False, 5, 3.0)
    assert ab['aborted'] and not ab['success'] and not ab['collided']


def _releasing_flow(timeout: float) -> GoalFlow:
    class Plan:
        feasible, stiffness, solve_s = True, np.full(15, 1.0), 0.25
    f = GoalFlow(step_limit_mm=5.0, unapplied_timeout=timeout)
    assert f.planned(f.new_goal([10.0, 0.0, 50.0]), Plan()) == 'accepted'
    assert f.phase == 'releasing'
    return f


def _drive_flow_release(f: GoalFlow, t0: float, t1: float, arm) -> list:
    """The node's any-goal release loop, without ROS.

    States at 40 Hz (``arm(sent, t) -> applied``), ticks at 20 Hz publishing what
    :meth:`GoalFlow.release_command` returns. Returns ``[(t, command or None)]``.
    """
    out, sent, t, i = [], [], t0, 0
    while t < t1:
        applied = np.asarray(arm(sent, t), float)
        f.set_applied(applied, t)
        if i % 2 == 0 and f.phase in ('releasing', 'done'):
            cmd, _ = f.release_command(applied, sent[-1] if sent else None)
            out.append((t, cmd))
            if cmd is not None:
                sent.append(cmd.copy())
        t += 0.025
        i += 1
    return out


def test_an_any_goal_release_the_arm_refuses_is_resent_once_then_given_up_and_holds():
    """GoalFlow's own release ends like an episode's: never a stall for ever.

    The loaded arm keeps applying 50 mm whatever is sent: the release step (45 mm, within the
    step limit) is repeated while on its way, re-sent once after ``unapplied_timeout`` s, and as
    long again after that the flow gives up: ``done`` with a ``command_unapplied`` reason, an
    aborted outcome, and nothing more sent, ever.
    """
    timeout = 0.5
    f = _releasing_flow(timeout)
    out = _drive_flow_release(f, 1.0, 4.0, lambda sent, t: [50.0, 0.0, 0.0])
    t_end = next(t for t, c in out if c is None)
    assert 1.0 + 2 * timeout - 1e-9 <= t_end <= 1.0 + 2 * timeout + 0.15
    before = [c for t, c in out if t < t_end]
    assert before and all(np.array_equal(c, [45.0, 0.0, 0.0]) for c in before)
    assert all(c is None for t, c in out if t >= t_end)            # holding
    assert f.phase == 'done' and f.release_reason.startswith('command_unapplied')
    assert '[45.0, 0.0, 0.0]' in f.release_reason and '[50.0, 0.0, 0.0]' in f.release_reason
    rec = f.release_outcome([0.0, 0.0, 60.0])
    assert rec['aborted'] and not rec['success'] and rec['reason'] == f.release_reason
    assert rec['steps'] == 0 and rec['final_distance_mm'] == round(float(np.hypot(10, 10)), 3)
    assert f.release_outcome(None)['final_tip_mm'] is None
    # a released arm later, or the command after all: nothing moves, nothing is sent
    f.set_applied([45.0, 0.0, 0.0], 5.0)
    assert f.release_command([0.0, 0.0, 0.0], [45.0, 0.0, 0.0]) == (None, False)
    assert f.phase == 'done'


def test_an_any_goal_release_step_the_resend_delivers_goes_on_to_heating():
    """A lost release step that the re-send delivers: the release goes on and finishes."""
    timeout = 0.5
    f = _releasing_flow(timeout)
    # the arm loses every command until just after the re-send, then applies what it gets
    out = _drive_flow_release(f, 1.0, 4.0, lambda sent, t: sent[-1] if t > 1.0 + timeout + 0.06
                              else [20.0, 0.0, 0.0])
    assert f.phase == 'heating' and f.release_reason == ''
    sent = [c for _, c in out]
    assert all(c is not None for c in sent) and np.all(sent[-1] == 0.0)
    assert all(np.all(np.abs(b - a) <= 5.0 + 1e-9) for a, b in zip(sent, sent[1:]))


# ------------------------------------------------------------------------------------------
# the stiffness gate
# ------------------------------------------------------------------------------------------

TH = ThermalParams.from_config()


def _gate(**kw):
    return StiffnessGate(3 * N, TH, tolerance=0.05, settle_time=0.5, input_timeout=1.0, **kw)


def test_gate_waits_for_released_tendons_then_settles():
    g = _gate()
    g.set_stiffness(np.full(3 * N, 2.5), 0.0)
    assert g.set_target(np.full(3 * N, 1.0), 0.0)
    g.set_tendons([0.02, 0.0, 0.0], [0.1, 0.0, 0.0], 0.0)
    st = g.tick(0.1)
    assert not st.publish_setpoints and st.waiting_kind == 'loaded' and st.ready is False
    g.set_tendons([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.2)
    st = g.tick(0.2)
    assert st.publish_setpoints and st.ready is False
    np.testing.assert_allclose(g.setpoints, temperature_for_stiffness(np.full(3 * N, 1.0)))
    g.set_stiffness(np.full(3 * N, 1.02), 0.3)
    assert g.tick(0.3).ready is False                   # within tolerance, not settled
    g.set_stiffness(np.full(3 * N, 1.02), 0.85)
    assert g.tick(0.85).ready is True
    g.set_stiffness(np.full(3 * N, 2.5), 0.9)           # the arm was reset
    assert g.tick(0.9).ready is False
    assert not g.set_target(np.full(3 * N, 1.0), 1.0)   # the same target is not new


def test_gate_restarted_on_joints_that_meet_the_target_never_drops_readiness():
    g = _gate(start=0.0)
    assert g.set_target(np.full(3 * N, 1.0), 0.0)
    assert g.tick(0.5).ready is None                    # no reading yet: undecided
    g.set_tendons([0.03, 0.0, 0.0], [0.08, 0.0, 0.0], 0.6)   # loaded: an episode runs
    g.set_stiffness(np.full(3 * N, 1.01), 0.6)
    st = g.tick(0.6)
    assert st.publish_setpoints and st.ready is None    # applied at once, settling
    g.set_stiffness(np.full(3 * N, 1.01), 1.2)
    assert g.tick(1.2).ready is True
    # a new target the joints also meet keeps readiness (and needs no release)
    assert g.set_target(np.full(3 * N, 1.03), 1.3)
    st = g.tick(1.3)
    assert st.publish_setpoints and st.ready is True
    # a real change while loaded: readiness false, waits for release
    assert g.set_target(np.full(3 * N, 0.5), 1.4)
    st = g.tick(1.4)
    assert st.ready is False and not st.publish_setpoints and st.waiting_kind == 'loaded'


def test_gate_without_readings_decides_false_after_the_startup_timeout():
    g = _gate(start=0.0, startup_timeout=2.0)
    g.set_target(np.full(3 * N, 1.0), 0.0)
    assert g.tick(1.9).ready is None and g.tick(2.1).ready is False


def test_tendon_state_by_name():
    d, t = tendon_state(['vsj_1_1', 'tendon_3', 'tendon_1', 'tendon_2'], [0.5, 0.03, 0.01, 0.02],
                        [9.0, 0.3, 0.1, 0.2])
    np.testing.assert_allclose(d, [0.01, 0.02, 0.03])
    np.testing.assert_allclose(t, [0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match='tendon_2'):
        tendon_state(['tendon_1', 'tendon_3'], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match='finite'):
        tendon_state(['tendon_1', 'tendon_2', 'tendon_3'], [0.0, math.nan, 0.0], [0.0] * 3)


def test_only_states_of_the_last_command_count_as_fresh():
    """Only states of the last command count as fresh.

    States still queued from before the command (applied = the previous command) do not let the
    next step run on an old state.
    """
    c = _controller([np.array([1.0, 0.0, 0.0])] * 10, max_steps=0)
    _feed(c, 0.0)
    assert c.tick(0.05, True).kind == 'command'            # D = 5
    _feed(c, 0.06, 3, applied=[0.0, 0.0, 0.0])              # three old, queued states
    assert c.tick(0.07, True).kind == 'wait_state'
    _feed(c, 0.08, 2)                                        # two states of D = 5
    d = c.tick(0.09, True)
    assert d.kind == 'command' and not d.clamped
    np.testing.assert_allclose(d.command_mm, [10.0, 0.0, 0.0])


def test_an_arm_that_does_not_apply_the_commands_is_named():
    """A refusing arm (sim_node's max_command_step below step_limit) keeps the previous command.

    The controller waits (it never steps on a state its command did not produce) and, after
    UNAPPLIED_STATES such states, says why; once the arm applies the command it goes on. Also
    while releasing. Not while an ordinary command is on its way, nor after the episode ended.
    """
    c = _controller([np.array([1.0, 0.0, 0.0])] * 10, max_steps=0)
    _feed(c, 0.0, 30)                                       # no command yet: nothing to apply
    assert c.tick(0.05, True).kind == 'command' and c.command_unapplied == ''
    _feed(c, 0.06, 2, applied=[0.0, 0.0, 0.0])              # on its way: normal
    assert c.tick(0.07, True).kind == 'wait_state' and c.command_unapplied == ''
    _feed(c, 0.08, UNAPPLIED_STATES - 2, applied=[0.0, 0.0, 0.0])    # the arm refused it
    assert c.tick(0.5, True).kind == 'wait_state'
    why = c.command_unapplied
    assert 'not applied our last command [5.0, 0.0, 0.0] mm' in why and 'max_command_step' in why
    assert c.phase == Phase.RUNNING and not c.done           # no jump: it kept the previous one
    _feed(c, 0.55, 2)                                        # applied after all
    assert c.command_unapplied == '' and c.tick(0.6, True).kind == 'command'
    # a restarted policy releasing a loaded arm that refuses the release steps
    r = _controller([], max_steps=0)
    _feed(r, 1.0, 1, applied=[50.0, 0.0, 0.0])
    d = r.tick(1.01, True)
    assert d.kind == 'release' and r.command_unapplied == ''
    _feed(r, 1.02, UNAPPLIED_STATES, applied=[50.0, 0.0, 0.0])
    assert r.tick(1.5, True).kind == 'release' and 'not applied' in r.command_unapplied
    # after the episode: nothing is expected of the arm
    r.finish('max_steps')
    assert r.command_unapplied == ''


def _refusing_arm(c, t0, t1, applied, ready=True, dt=0.02, tick_every=3):
    """States of an arm that keeps applying ``applied`` (mm) from ``t0`` to ``t1`` s (50 Hz).

    The controller ticks after every ``tick_every``-th state; returns ``[(t, decision)]``.
    """
    out, i, t = [], 0, t0
    while t < t1 - 1e-9:
        _feed(c, t, 1, applied=applied)
        i += 1
        if i % tick_every == 0:
            out.append((t, c.tick(t + 0.001, ready)))
        t += dt
    return out


def test_a_command_the_arm_never_applies_is_resent_once_then_the_episode_ends_and_holds():
    """The defined end of a refused command (sim_node's guard tighter than step_limit).

    The arm keeps applying the command before ours: for ``unapplied_timeout`` s the controller
    waits; then it re-sends the same command once (within the step limit of the applied one);
    still refused ``unapplied_timeout`` s later, the episode ends with ``command_unapplied`` and
    nothing more is sent, ever, until ``reset()`` starts the next episode (which, on the released
    arm, steps again).
    """
    timeout = 0.8
    c = _controller([np.array([1.0, 0.5, 0.0])] * 100, max_steps=0, unapplied_timeout=timeout)
    _, t = _run(c, 0.0, n=4)                        # four accepted steps: D = [20, 10, 0]
    held = c.d_cmd.copy()
    np.testing.assert_allclose(held, [20.0, 10.0, 0.0])
    d = _run(c, t, n=1)[0][0]                       # the step the arm will refuse
    assert d.kind == 'command'
    refused = d.command_mm.copy()
    np.testing.assert_allclose(refused, [25.0, 12.5, 0.0])
    # from the next state on, the arm applies only `held`
    t0 = t + 0.12
    ds = _refusing_arm(c, t0, t0 + 3 * timeout, held)
    sent = [(tt, x) for tt, x in ds if x.command_mm is not None]
    # exactly one command went out: the refused one again, after the timeout, on the rule
    assert len(sent) == 1, [(round(tt, 3), x.kind) for tt, x in sent]
    t_resend, resend = sent[0]
    assert resend.kind == 'resend'
    np.testing.assert_array_equal(resend.command_mm, refused)
    assert np.all(np.abs(resend.command_mm - held) <= 5.0 + 1e-12)
    assert timeout - 1e-9 <= t_resend - t0 <= timeout + 0.1
    # then the end, one timeout after the re-send, with the reason; before it only waiting
    t_end = next(tt for tt, x in ds if x.kind == 'done')
    assert timeout - 1e-9 <= t_end - t_resend <= timeout + 0.1
    assert all(x.kind == 'wait_state' for tt, x in ds if tt < t_end and x is not resend)
    assert c.phase == Phase.DONE and c.done and c.done_reason.startswith('command_unapplied')
    assert c.status().startswith('done: command_unapplied')
    assert c.steps == 5
    # holding: states of every kind (the same, a released arm, the command after all) and
    # readiness changes send nothing
    later = _refusing_arm(c, t_end + 0.1, t_end + 2.0, held)
    later += _refusing_arm(c, t_end + 2.0, t_end + 3.0, [0.0, 0.0, 0.0], ready=False)
    later += _refusing_arm(c, t_end + 3.0, t_end + 4.0, refused)
    assert later and all(x.kind == 'done' and x.command_mm is None for _, x in later)
    assert c.command_unapplied == ''                 # nothing is expected of the arm any more
    # the next episode starts normally: reset, the loaded arm released, then steps
    c.reset()
    d = _run(c, t_end + 4.0, applied=refused)[0][0]
    assert d.kind == 'release'
    np.testing.assert_allclose(d.command_mm, refused - [5.0, 5.0, 0.0])
    seen = _follow_release(c, t_end + 4.1, [refused, d.command_mm])
    assert np.all(seen[-1] == 0.0) and c.phase == Phase.WAIT_READY
    d = _run(c, t_end + 10.0, applied=[0.0, 0.0, 0.0])[0][0]
    assert d.kind == 'command' and c.phase == Phase.RUNNING and not c.done
    np.testing.assert_allclose(d.command_mm, [5.0, 2.5, 0.0])


def test_a_lost_command_that_the_resend_delivers_lets_the_episode_go_on():
    c = _controller([np.array([1.0, 0.0, 0.0])] * 100, max_steps=0, unapplied_timeout=0.5)
    _, t = _run(c, 0.0, n=2)                        # D = [10, 0, 0], applied
    d = _run(c, t, n=1)[0][0]
    np.testing.assert_allclose(d.command_mm, [15.0, 0.0, 0.0])
    ds = _refusing_arm(c, t + 0.12, t + 0.9, [10.0, 0.0, 0.0])
    assert [x.kind for _, x in ds if x.command_mm is not None] == ['resend']
    # it arrives: two states of it, and the episode steps on
    d = _run(c, t + 1.0, applied=[15.0, 0.0, 0.0])[0][0]
    assert d.kind == 'command' and not c.done
    np.testing.assert_allclose(d.command_mm, [20.0, 0.0, 0.0])
    # a second loss gets its own re-send (the first one's is not held against it)
    ds = _refusing_arm(c, t + 1.2, t + 1.9, [15.0, 0.0, 0.0])
    assert [x.kind for _, x in ds if x.command_mm is not None] == ['resend'] and not c.done


def test_a_resend_the_rule_no_longer_allows_ends_the_episode_at_once():
    """``step_limit`` lowered at run time: the refused command is now too far from the arm."""
    c = _controller([np.array([1.0, 0.0, 0.0])] * 100, max_steps=0, unapplied_timeout=0.5)
    _, t = _run(c, 0.0, n=2)
    assert _run(c, t, n=1)[0][0].kind == 'command'  # 15 mm, the arm keeps 10
    c.step_limit_mm = 2.0
    ds = _refusing_arm(c, t + 0.12, t + 1.5, [10.0, 0.0, 0.0])
    assert all(x.command_mm is None for _, x in ds)
    assert c.done_reason.startswith('command_unapplied') and 'not allowed' in c.done_reason
    t_end = next(tt for tt, x in ds if x.kind == 'done')
    assert t_end - (t + 0.12) <= 0.5 + 0.1


def test_a_release_the_arm_refuses_ends_and_holds_too():
    """A restarted policy releasing a loaded arm whose guard refuses the release steps."""
    r = _controller([], max_steps=0, unapplied_timeout=0.5)
    _feed(r, 1.0, 1, applied=[50.0, 0.0, 0.0])
    d = r.tick(1.01, True)
    assert d.kind == 'release'
    np.testing.assert_allclose(d.command_mm, [45.0, 0.0, 0.0])
    ds = _refusing_arm(r, 1.02, 3.0, [50.0, 0.0, 0.0])
    t_end = next(tt for tt, x in ds if x.kind == 'done')
    assert r.done_reason.startswith('command_unapplied') and r.phase == Phase.DONE
    # before the end: the same release step (repeated while on its way, and re-sent once), all
    # within the step limit of the applied command; after it: nothing
    before = [x.command_mm for tt, x in ds if tt < t_end and x.command_mm is not None]
    assert before and all(np.array_equal(b, [45.0, 0.0, 0.0]) for b in before)
    assert all(x.command_mm is None for tt, x in ds if tt >= t_end)
    assert 1.02 + 2 * 0.5 - 1e-9 <= t_end <= 1.02 + 2 * 0.5 + 0.15


def test_states_missing_for_a_while_are_a_hold_not_an_unapplied_command():
    """A gap in the states (a simulator away) does not count towards ``unapplied_timeout``."""
    c = _controller([np.array([1.0, 0.0, 0.0])] * 100, max_steps=0, unapplied_timeout=0.5,
                    input_timeout=0.5)
    _, t = _run(c, 0.0, n=2)
    assert _run(c, t, n=1)[0][0].kind == 'command'
    _refusing_arm(c, t + 0.12, t + 0.3, [10.0, 0.0, 0.0])     # refused briefly, then silence
    assert c.tick(t + 3.0, True).kind == 'hold'
    ds = _refusing_arm(c, t + 3.0, t + 3.3, [10.0, 0.0, 0.0])  # back, still the old command
    assert all(x.kind == 'wait_state' for _, x in ds) and not c.done


def test_measured_rule_clamps_around_the_applied_command():
    """The re-synchronisation rule clamps around the applied command.

    Within step_limit of what the arm applies, in range, named 'measured' (not 'step'); a NaN
    entry falls back to the applied command.
    """
    applied = np.array([50.0, 0.0, 168.0])
    cmd, what = measured_rule([60.0, -3.0, 172.0], applied, 5.0, 170.0)
    np.testing.assert_allclose(cmd, [55.0, 0.0, 170.0])
    assert what == 'measured,range'
    cmd, what = measured_rule([52.0, 1.0, 166.0], applied, 5.0, 170.0)
    np.testing.assert_allclose(cmd, [52.0, 1.0, 166.0])
    assert what == ''
    cmd, what = measured_rule([np.nan, 1.0, 166.0], applied, 5.0, 170.0)
    np.testing.assert_allclose(cmd, [50.0, 1.0, 166.0])
    assert what == 'nan'
