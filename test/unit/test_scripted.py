"""Scripted demonstration episodes (origami_ros.envs.scripted) and the two demonstrators."""
from __future__ import annotations

import numpy as np

from origami_ros.design.rollout import library_demonstrations
from origami_ros.envs.core import ReachCore
from origami_ros.envs.goals import GoalLibrary
from origami_ros.envs.scripted import scripted_episodes
from origami_ros.envs.tasks import load_task


def _commands(obs: np.ndarray, n_arms: int) -> np.ndarray:
    """Commanded displacements (steps, arms, 3) from observations of arms that never ended."""
    return obs[:, :3].reshape(-1, n_arms, 3)


def test_scripted_episodes_move_at_most_one_step_towards_the_target():
    task = load_task('reach', max_steps=12)
    core = ReachCore(task, 2)
    core.set_stiffness(np.ones((2, 15)))
    core.reset()
    D = np.array([[30.0, 0.0, 12.0], [0.0, 22.0, 7.0]])
    obs, act = scripted_episodes(core, lambda c: D, task.action_max_mm)
    assert obs.shape == (2 * 12, 39) and act.shape == (2 * 12, 3) and act.dtype == np.float32
    # independent expectation: from 0, each tendon moves by min(5 mm, what is left) a step
    t = np.arange(12)[:, None, None]
    want = np.minimum(task.action_max_mm * t, D[None])
    np.testing.assert_allclose(_commands(obs, 2), want, atol=1e-12)
    np.testing.assert_allclose(act.reshape(12, 2, 3),
                               np.clip((D[None] - want) / task.action_max_mm, -1, 1), atol=1e-6)
    np.testing.assert_allclose(core.d_cmd, D)


class _StubCore:
    """Two arms whose episodes end at fixed steps (arm 0 after step 3, arm 1 after step 5)."""

    def __init__(self):
        self.B = 2
        self.task = type('T', (), {'max_steps': 50})()
        self.d_cmd = np.zeros((2, 3))
        self.t = 0

    def observation(self):
        return np.full((2, 4), float(self.t)) + np.arange(2)[:, None] * 100.0

    def step(self, a):
        self.d_cmd = self.d_cmd + 5.0 * a
        self.t += 1
        return None, np.array([self.t >= 3, self.t >= 5]), None, None


def test_scripted_episodes_stop_recording_an_arm_whose_episode_ended():
    obs, act = scripted_episodes(_StubCore(), lambda c: np.full((2, 3), 100.0), 5.0)
    # arm 0 recorded at steps 0-2, arm 1 at steps 0-4, then the run stops (not 50 steps)
    np.testing.assert_array_equal(obs[:, 0], [0, 100, 1, 101, 2, 102, 103, 104])
    np.testing.assert_array_equal(act, np.ones((8, 3)))


def test_library_demonstrations_go_through_the_waypoint_then_to_the_final_command():
    task = load_task('reach', max_steps=20)
    way, final = np.array([10.0, 0.0, 0.0]), np.array([10.0, 20.0, 0.0])
    lib = GoalLibrary(goal=np.array([[0.0, 0.0, 150.0]]), stiffness=np.ones((1, 15)),
                      hint=np.concatenate([way, final])[None], task='reach')
    core = ReachCore(task, 1)
    obs, act = library_demonstrations(core, lib, 1, seed=0)
    cmd = obs[:, :3]
    # to the waypoint first (2 steps of 5 mm along x), then along y to the final command
    want = [[0, 0, 0], [5, 0, 0], [10, 0, 0], [10, 5, 0], [10, 10, 0], [10, 15, 0]]
    np.testing.assert_allclose(cmd[:6], want, atol=1e-12)
    np.testing.assert_allclose(cmd[-1], final, atol=1e-12)
    assert np.all(np.abs(act) <= 1.0) and len(obs) == 20
