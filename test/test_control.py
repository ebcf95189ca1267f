"""origami_ros.control without ROS: observation assembly, clamping, staleness, the step logic."""
import math

import numpy as np
import pytest

from origami_ros.control import (
    InputTracker,
    PolicyController,
    check_checkpoint_arm,
    chords_from_angles,
    clamp_command,
    parse_joint_states,
)
from origami_ros.envs.tasks import build_observation, observation_size
from origami_ros.model.params import ModelParams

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


def _feed(c, t, times=1):
    for _ in range(times):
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
    d = c.tick(0.2, True)
    np.testing.assert_allclose(d.command_mm, 0.8)
    assert 'range' in d.clamped
    d = c.tick(1.0, True)                                          # inputs 1 s old
    assert d.kind == 'hold' and 'joint_states is 1.00 s old' in d.reason
    np.testing.assert_allclose(d.command_mm, 0.8)                  # repeats the last command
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
