"""Reaching environments; ``origami_ros/OrigamiReach-v0`` is registered with Gymnasium on use.

The names below are imported on first use (PEP 562): ``origami_ros.envs.tasks`` (task tables,
observations) and the like load without Gymnasium and the model's kernels, so nodes and CLIs
start fast. Reading ``ENV_ID`` or ``OrigamiReachEnv`` imports the environment and registers it.
"""
from __future__ import annotations

import importlib

_ENV_ID = 'origami_ros/OrigamiReach-v0'
_NAMES = {'build_observation': 'tasks', 'design': 'tasks', 'load_task': 'tasks',
          'observation_size': 'tasks', 'OrigamiReachEnv': 'reach_env'}

__all__ = ['ENV_ID', 'OrigamiReachEnv', 'build_observation', 'design', 'load_task',
           'observation_size']


def register() -> str:
    """Register ``origami_ros/OrigamiReach-v0`` with Gymnasium (once); returns the id."""
    import gymnasium as gym  # noqa: PLC0415
    if _ENV_ID not in gym.registry:
        gym.register(id=_ENV_ID, entry_point='origami_ros.envs.reach_env:OrigamiReachEnv')
    return _ENV_ID


def __getattr__(name: str):
    if name == 'ENV_ID':
        value = register()
    elif name in _NAMES:
        value = getattr(importlib.import_module(f'{__name__}.{_NAMES[name]}'), name)
        if name == 'OrigamiReachEnv':
            register()
    else:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    globals()[name] = value
    return value
