"""The shipped any-goal controllers and origami-reach."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from origami_ros.coopt.checkpoint import load_policy
from origami_ros.design import plan_reach
from origami_ros.design.rollout import run_open_loop, run_policy
from origami_ros.envs.tasks import load_task, observation_size
from origami_ros.locate import default_checkpoint

TASKS = ['reach', 'one_obstacle', 'two_obstacles']


def _policy(task):
    ck = default_checkpoint(task, 'any_goal')
    assert ck is not None, f'checkpoints/{task}/any_goal is missing'
    return ck, load_policy(ck, n_modules=5)


@pytest.mark.parametrize('task', TASKS)
def test_checkpoint_is_an_any_goal_checkpoint(task):
    ck, pol = _policy(task)
    assert pol.design['any_goal'] and pol.task == task
    assert pol.obs_size == observation_size(5) + 6
    for f in ('policy.zip', 'vecnormalize.pkl', 'design.json', 'config.yaml', 'command.txt',
              'curve.csv', 'curve.png', 'goal_library.npz'):
        assert (ck / f).is_file(), f
    assert not (ck / 'tensorboard').exists()


def test_actions_depend_on_the_goal():
    """Same arm state, design and hint, only the goal differs: the policy acts differently."""
    _, pol = _policy('one_obstacle')
    spec = load_task('one_obstacle')
    rng = np.random.default_rng(3)
    n = observation_size(5)
    base = np.zeros(n + 6, dtype=np.float32)
    base[3:18] = rng.uniform(0.4, 2.5, 15)
    base[18:33] = 43.4
    base[33:36] = spec.goal
    base[36:39] = [0.0, 0.0, 189.0]
    base[39:] = [40.0, 60.0, 10.0, 40.0, 60.0, 10.0]
    other = base.copy()
    other[33:36] = spec.goal + np.array([15.0, -12.0, 10.0], dtype=np.float32)
    a, b = pol.act(base), pol.act(other)
    assert np.abs(a - b).max() > 1e-3


def test_closed_loop_reaches_different_goals():
    """Three planned goals: each episode ends near its own goal (not at one fixed point)."""
    _, pol = _policy('one_obstacle')
    spec = load_task('one_obstacle')
    goals = spec.goal_region.sample(np.random.default_rng(77), 3)
    plans = [plan_reach(g, spec, seed=i) for i, g in enumerate(goals)]
    assert all(p.feasible for p in plans)
    r = run_policy(pol, plans, spec)
    assert r['success'].sum() >= 2, r['final_distance_mm']
    assert not r['collided'].any()
    # each final tip is nearest its own goal
    d = np.linalg.norm(r['final_tip'][:, None] - goals[None], axis=2)
    assert np.all(np.argmin(d, axis=1) == np.arange(3))
    # the open loop follows the plan exactly on the model (the plan was simulated the same way)
    o = run_open_loop(plans, spec)
    np.testing.assert_allclose(o['final_tip'], [p.final_tip for p in plans], atol=1e-6)


def _reach(*args):
    p = subprocess.run([sys.executable, '-m', 'origami_ros.cli.reach', *args],
                       capture_output=True, text=True, timeout=300)
    return p.returncode, p.stdout, p.stderr


def test_origami_reach_feasible_goal():
    rc, out, err = _reach('--task', 'one_obstacle', '--goal=-55,5,45', '--json')
    res = json.loads(out.strip().splitlines()[-1])
    for k in ('goal_mm', 'feasible', 'stiffness', 'tendon_commands_mm', 'final_tip_mm',
              'final_distance_mm', 'collided', 'success', 'plan_s', 'steps'):
        assert k in res, k
    assert res['feasible'] and len(res['stiffness']) == 15
    assert rc == (0 if res['success'] else 1), err
    cmds = np.array(res['tendon_commands_mm'])
    assert len(cmds) == res['steps']
    steps = np.diff(np.vstack([np.zeros(3), cmds]), axis=0)
    assert np.abs(steps).max() <= 5.0 + 1e-6 and cmds.min() >= 0.0 and cmds.max() <= 170.0
    assert res['final_distance_mm'] == pytest.approx(
        np.linalg.norm(np.subtract(res['final_tip_mm'], res['goal_mm'])), abs=1e-3)


def test_origami_reach_infeasible_goal_exit_1():
    # a point inside the base plate: no tip gets there
    rc, out, _ = _reach('--task', 'one_obstacle', '--goal=0,0,1', '--json', '--time-limit', '2')
    res = json.loads(out.strip().splitlines()[-1])
    assert rc == 1 and not res['feasible'] and not res['success']
    assert np.all(np.isfinite(res['closest_tip_mm'])) and res['tendon_commands_mm'] == []


@pytest.mark.parametrize('args, words', [
    (['--task', 'one_obstacle', '--goal=1,2'], 'three'),
    (['--task', 'one_obstacle', '--goal=1,nan,3'], 'finite'),
    (['--task', 'one_obstacle', '--goal=0,0,400'], 'outside the workspace'),
    (['--task', 'one_obstacle', '--goal=-50,0,-20'], 'outside the workspace'),
    (['--task', 'nope', '--goal=-50,0,50'], 'unknown task'),
    (['--task', 'one_obstacle', '--goal=-50,0,50', '--checkpoint', '/nonexistent'],
     'does not exist'),
])
def test_origami_reach_bad_input_exit_2(args, words):
    rc, out, err = _reach(*args)
    assert rc == 2 and words in err, (rc, err)
