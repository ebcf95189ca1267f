"""When an episode has arrived: the tip held within the success radius (``docs/goals.md``).

At run time (``origami-reach``, ``policy_node``, ``origami-bringup``) an episode ends as soon as
the measured tip has been within the task's ``success_mm`` (3 mm) of the goal after
:data:`ARRIVAL_HOLD_STEPS` consecutive policy steps (the states of those steps' commands), with
``done_reason`` ``arrived``; it ends at ``max_steps`` otherwise. The arm then holds its last
command. Training and the offline evaluations keep the fixed-length episode of the environment
(``config/tasks.yaml`` ``max_steps``), so their numbers are unchanged. Pure numpy, no rclpy.
"""
from __future__ import annotations

import numpy as np

__all__ = ['ARRIVAL_HOLD_STEPS', 'held_within']

#: consecutive steps the tip must be within the success radius for the episode to end
ARRIVAL_HOLD_STEPS = 3


def held_within(held: int | np.ndarray, distance_mm: float | np.ndarray,
                radius_mm: float) -> int | np.ndarray:
    """The updated count of consecutive steps within ``radius_mm`` (scalars or arrays)."""
    d = np.asarray(distance_mm, dtype=np.float64)
    out = np.where(np.isfinite(d) & (d < float(radius_mm)), np.asarray(held) + 1, 0)
    return int(out) if out.ndim == 0 else out.astype(np.int64)
