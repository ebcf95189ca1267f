"""Any-goal episodes in the env core: goal, design and hint drawn per episode."""
from __future__ import annotations

import numpy as np
import pytest

from origami_ros.design import waypoint_path
from origami_ros.envs.goals import GoalLibrary, plan_hint
from origami_ros.envs.tasks import observation_size
from origami_ros.envs.vec_env import OrigamiReachVecEnv


def _library(m=7, seed=0):
    rng = np.random.default_rng(seed)
    return GoalLibrary(goal=rng.uniform(-60, -40, (m, 3)),
                       stiffness=rng.uniform(0.4, 2.5, (m, 15)),
                       hint=rng.uniform(0, 170, (m, 6)), task='reach')


def test_vec_env_draws_goal_design_and_hint_per_episode():
    lib = _library()
    v = OrigamiReachVecEnv(5, 'reach')
    v.set_goal_sampler(lib, seed=3)
    n = observation_size(5)
    obs = v.reset()
    assert obs.shape == (5, n + 6) and v.observation_space.shape == (n + 6,)
    goal = obs[:, n - 6:n - 3]      # layout: D, S, B, goal, tip, then the hint
    S = obs[:, 3:18]
    hint = obs[:, n:]
    for g, s, h in zip(goal, S, hint):
        i = int(np.argmin(np.linalg.norm(lib.goal - g, axis=1)))   # every row is one entry
        np.testing.assert_allclose(g, lib.goal[i], atol=1e-4)
        np.testing.assert_allclose(s, lib.stiffness[i], atol=1e-5)
        np.testing.assert_allclose(h, lib.hint[i], atol=1e-3)
    # the reward and distance use each arm's own goal: the same action, different distances
    _, _, _, infos = v.step(np.zeros((5, 3)))
    tip = np.array([i['tip_position'] for i in infos])
    np.testing.assert_allclose([i['distance'] for i in infos],
                               np.linalg.norm(tip - v.core.goal, axis=1), rtol=1e-12)
    assert len({tuple(np.round(g, 3)) for g in v.core.goal}) > 1


def test_sampler_rejects_designs_for_another_arm():
    v = OrigamiReachVecEnv(2, 'reach', n_modules=4)
    with pytest.raises(ValueError, match='stiffnesses'):
        v.set_goal_sampler(_library())


def test_plan_hint_is_waypoint_then_final():
    straight = waypoint_path([[40.0, 10.0, 0.0]])
    np.testing.assert_allclose(plan_hint(straight), [40, 10, 0, 40, 10, 0])
    bent = waypoint_path([[30.0, 0.0, 0.0], [30.0, 25.0, 12.0]])
    np.testing.assert_allclose(plan_hint(bent), [30, 0, 0, 30, 25, 12])
