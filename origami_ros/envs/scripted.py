"""Scripted episodes: drive every arm of a core towards a target command and record them.

The demonstrations that start a policy by behaviour cloning (fixed-goal co-optimisation,
:func:`origami_ros.coopt.warm_start.demonstrations`, and any goal,
:func:`origami_ros.design.rollout.library_demonstrations`) are episodes of one scripted
controller: every step moves each tendon straight towards a target displacement, by at most
one full action. They differ only in where the target is; this module runs the episodes.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .core import ReachCore


def scripted_episodes(core: ReachCore, target: Callable[[ReachCore], np.ndarray],
                      action_max_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """One episode per arm of ``core`` (already reset), steering each towards ``target(core)``.

    Every step the action is ``clip((target(core) - d_cmd) / action_max_mm, -1, 1)``; an arm
    whose episode ends (a collision with ``terminate_on_collision``) is recorded no further,
    and the run stops early once every arm has ended, else after ``max_steps``.

    Args:
        core: the arms, reset, with their designs (and goals, hints) set.
        target: ``core -> (B, 3)`` target displacements (mm) for this step; called once a step
            before the step, so it may keep state (e.g. a waypoint passed).
        action_max_mm: the largest tendon change of one action (mm).

    Returns:
        Observations (M, obs) and actions (M, 3) float32 in [-1, 1] of the recorded steps, in
        step order (all live arms of step 0, then of step 1, ...).
    """
    alive = np.ones(core.B, dtype=bool)
    obs, act = [], []
    for _ in range(core.task.max_steps):
        a = np.clip((target(core) - core.d_cmd) / action_max_mm, -1.0, 1.0)
        obs.append(core.observation()[alive])
        act.append(a[alive])
        _, term, _, _ = core.step(a)
        alive &= ~term
        if not alive.any():
            break
    return np.concatenate(obs), np.concatenate(act).astype(np.float32)
