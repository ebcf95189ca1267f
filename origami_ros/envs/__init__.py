"""Reaching environments. Importing this module registers ``origami_ros/OrigamiReach-v0``."""
import gymnasium as gym

from .reach_env import OrigamiReachEnv
from .tasks import build_observation, design, load_task, observation_size

ENV_ID = 'origami_ros/OrigamiReach-v0'
if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point='origami_ros.envs.reach_env:OrigamiReachEnv')

__all__ = ['ENV_ID', 'OrigamiReachEnv', 'build_observation', 'design', 'load_task',
           'observation_size']
