"""Per-episode goals and designs for the any-goal controller (no rclpy).

A :class:`GoalLibrary` holds planner results for seeded goals of a task's goal region
(:func:`origami_ros.design.plan_reach`): the goal, the planned design ``S`` and two hints from
the plan, its waypoint (the end of the first segment of its tendon path; the final
displacement for a straight path) and its final displacement ``D*``. The env core draws one
entry per episode (:meth:`origami_ros.envs.core.ReachCore.set_goal_sampler`); the policy sees
goal, design and hints in its observation and closes the loop on the measured state.

Why a library of planner results (and not a goal-conditioned design distribution co-optimised
with the policy): the planner already gives, for every goal it can reach, a design and a
collision-free path that reaches it on the model, in well under a second; the library makes
the training distribution exactly the one the deployed system produces (goal -> planner ->
design -> policy), and it costs no extra learning problem on 2 CPU cores.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

HINT_SIZE = 6   # plan waypoint (3, mm) and plan final displacement (3, mm)


@dataclass
class GoalLibrary:
    """Goals with their planned designs and hints.

    Attributes:
        goal: (M, 3) goals, mm.
        stiffness: (M, 3N) planned designs.
        hint: (M, 6) plan waypoint and final displacement, mm.
        task: task name.
    """

    goal: np.ndarray
    stiffness: np.ndarray
    hint: np.ndarray
    task: str

    def __post_init__(self) -> None:
        m = len(self.goal)
        if (m == 0 or self.goal.shape != (m, 3) or len(self.stiffness) != m
                or self.hint.shape != (m, HINT_SIZE)):
            raise ValueError(f'goal library: inconsistent shapes goal {self.goal.shape}, '
                             f'stiffness {self.stiffness.shape}, hint {self.hint.shape}')

    def __len__(self) -> int:
        return len(self.goal)

    def sample(self, rng: np.random.Generator, n: int) -> dict:
        """``n`` entries drawn uniformly with replacement.

        Returns:
            ``goal`` (n, 3), ``stiffness`` (n, 3N), ``hint`` (n, 6).
        """
        i = rng.integers(len(self), size=int(n))
        return {'goal': self.goal[i], 'stiffness': self.stiffness[i], 'hint': self.hint[i]}

    def save(self, path: str | Path) -> None:
        """Write ``.npz`` atomically (temporary file + rename)."""
        path = Path(path)
        tmp = path.with_name(path.name + '.partial.npz')
        np.savez_compressed(tmp, goal=self.goal, stiffness=self.stiffness, hint=self.hint,
                            task=np.array(self.task))
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path) -> GoalLibrary:
        """Read a library written by :meth:`save`."""
        with np.load(path) as z:
            return cls(goal=z['goal'].astype(np.float64),
                       stiffness=z['stiffness'].astype(np.float64),
                       hint=z['hint'].astype(np.float64), task=str(z['task']))


def relative_hint(hint: np.ndarray, d_cmd: np.ndarray) -> np.ndarray:
    """The hint as the policy observes it: (waypoint - D, D* - D), float32 (..., 6) mm.

    Relative to the current command ``d_cmd`` (..., 3) mm, the plan-following action is nearly
    linear in the observation, which is why the hint is given this way: a behaviour-cloned
    policy fits it far better than the absolute hint (seen during development; there is no
    shipped benchmark of it, so no number is claimed here).
    """
    d = np.asarray(d_cmd, dtype=np.float64)
    rel = np.asarray(hint, dtype=np.float64) - np.concatenate([d, d], axis=-1)
    return rel.astype(np.float32)


def plan_hint(tendon_path: np.ndarray) -> np.ndarray:
    """The observation hint of a plan: its waypoint and final displacement, (6,) mm.

    The waypoint is the last row of the path's first straight segment (where the direction of
    the path first changes); for a straight path it is the final displacement.
    """
    p = np.asarray(tendon_path, dtype=np.float64)
    final = p[-1]
    if len(p) < 3:
        return np.concatenate([final, final])
    d = np.diff(p, axis=0)
    u = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    turn = np.where(np.linalg.norm(u[1:] - u[:-1], axis=1) > 1e-6)[0]
    way = p[turn[0] + 1] if len(turn) else final
    return np.concatenate([way, final])
