"""Environments: API checks, batched VecEnv == single env, reward and termination semantics."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import origami_ros.envs  # noqa: F401  (registers the env id)
from origami_ros.envs import ENV_ID, OrigamiReachEnv, load_task
from origami_ros.envs.vec_env import OrigamiReachVecEnv


@pytest.mark.parametrize('task', ['reach', 'one_obstacle', 'two_obstacles'])
def test_gymnasium_check_env(task):
    env = gym.make(ENV_ID, task=task, stiffness='S4', max_steps=10)
    gym_check_env(env.unwrapped, skip_render_check=True)


def test_sb3_check_env():
    sb3_check_env(OrigamiReachEnv('one_obstacle', 5, stiffness='S1', max_steps=10), warn=True)


def test_info_fields_and_reward():
    env = gym.make(ENV_ID, task='one_obstacle', stiffness='S4')
    obs, info = env.reset(seed=1)
    assert obs.shape == (39,)
    obs, r, term, trunc, info = env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
    for k in ('tip_position', 'distance', 'collision', 'success', 'stiffness'):
        assert k in info
    goal = np.array([-50.0, 0.0, 50.0])
    assert info['distance'] == pytest.approx(np.linalg.norm(info['tip_position'] - goal))
    # paper's reward with defaults r_c = 10, r_s = 1, r_d = 1 (no collision, far from the goal)
    assert not info['collision']
    assert r == pytest.approx(1.0 / (0.2 + info['distance']))
    # commanded displacements: the action is scaled to 5 mm
    np.testing.assert_allclose(obs[:3], [5.0, 0.0, 0.0])


def test_episode_length_and_clamping():
    env = OrigamiReachEnv('reach', 5, stiffness='S4', max_steps=7)
    env.reset()
    for _ in range(7):
        obs, r, term, trunc, info = env.step(np.array([-1.0, 1.0, 1.0], dtype=np.float32))
    assert trunc and not term
    assert obs[0] == 0.0 and obs[1] == pytest.approx(35.0)   # kept in [0, 170]


def test_collision_terminates():
    """Pulling tendon 2 (face 2 faces -x) on a soft arm folds it into the wall at x = -25."""
    env = OrigamiReachEnv('one_obstacle', 5, stiffness=[0.5] * 15, max_steps=100)
    env.reset()
    hit = False
    for _ in range(100):
        obs, r, term, trunc, info = env.step(np.array([0.0, 1.0, 0.0], dtype=np.float32))
        if info['collision']:
            hit = True
            assert term and r < -9.0 and not info['success']
            break
    assert hit


def test_vecenv_matches_single_env():
    rng = np.random.default_rng(0)
    n_envs, steps = 4, 30
    designs = rng.uniform(0.4, 2.5, (n_envs, 15))
    venv = OrigamiReachVecEnv(n_envs, 'two_obstacles', 5, max_steps=12)
    venv.set_designs(designs)
    obs_v = venv.reset()
    singles = [OrigamiReachEnv('two_obstacles', 5, stiffness=designs[i], max_steps=12)
               for i in range(n_envs)]
    obs_s = [e.reset()[0] for e in singles]
    np.testing.assert_allclose(obs_v, np.array(obs_s), rtol=0, atol=1e-5)
    for _ in range(steps):
        a = rng.uniform(-1, 1, (n_envs, 3)).astype(np.float32)
        obs_v, r_v, d_v, info_v = venv.step(a)
        for i, e in enumerate(singles):
            o, r, term, trunc, info = e.step(a[i])
            assert d_v[i] == (term or trunc)
            assert r_v[i] == pytest.approx(r, abs=1e-6)
            if term or trunc:
                np.testing.assert_allclose(info_v[i]['terminal_observation'], o, atol=1e-4)
                o, _ = e.reset()
            np.testing.assert_allclose(obs_v[i], o, atol=1e-4)
            np.testing.assert_allclose(info_v[i]['tip_position'], info['tip_position'], atol=1e-9)


def test_task_definitions():
    t = load_task('two_obstacles')
    np.testing.assert_allclose(t.goal, [-50, 0, 50])
    assert len(t.obstacles) == 2 and t.obstacles[1].x0 == -60 and t.obstacles[1].z_lo == 135
    with pytest.raises(ValueError, match='unknown task'):
        load_task('fly')
    with pytest.raises(ValueError):
        OrigamiReachEnv('reach', 5, stiffness=[1.0] * 14)
