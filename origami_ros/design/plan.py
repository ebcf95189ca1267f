"""The result of planning one goal: :class:`ReachPlan` (no rclpy)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from origami_ros.envs.tasks import TaskSpec

from .polish import force_margin
from .search import GoalSearch
from .settings import SETTINGS

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ['ReachPlan', 'check_goal', 'plan_result']


@dataclass
class ReachPlan:
    """A design and tendon path for one goal.

    Attributes:
        goal_mm: (3,) the goal, mm.
        task: task name.
        stiffness: (3N,) design.
        tendon_path: (K, 3) commanded displacements, mm: row 0 is D = 0, each row changes every
            tendon by at most 5 mm, all in [0, d_max].
        final_tip: (3,) simulated tip at the end of the path, mm.
        final_distance_mm: distance of ``final_tip`` to the goal, mm.
        min_clearance_mm: smallest margin to collision over every step of the path, mm
            (``inf`` without obstacles; negative: a collision).
        feasible: final distance < success radius and the path more than the plain stages'
            clearance (``plain_clearance_mm``) clear of every obstacle at every step.
        closest_tip: (3,) the closest collision-free tip found (for an infeasible goal the
            closest reachable point the search saw; equals ``final_tip`` when feasible).
        solve_s: wall-clock planning time, s.
        method: how the plan was found (``robust``, ``robust-waypoint``, ``design-search``,
            ``library``,
            ``waypoint``, ``cma``, or ``none``).
    """

    goal_mm: np.ndarray
    task: str
    stiffness: np.ndarray
    tendon_path: np.ndarray
    final_tip: np.ndarray
    final_distance_mm: float
    min_clearance_mm: float
    feasible: bool
    closest_tip: np.ndarray
    solve_s: float
    method: str = 'library'
    stats: dict = field(default_factory=dict)

    @property
    def rated_robust(self) -> bool:
        """Whether the planner rates the goal robust: feasible, score >= ``scenario_good``.

        The scenario score (:func:`~origami_ros.design.scenarios.scenario_scores`: the share
        of perturbed arms, stiffness off the design by the training randomisation's ±10 % and
        ±0.05, on which the commands alone still reach the goal) is known before the arm
        moves, so a goal rated fragile can be announced as one a real arm may miss
        (``policy_node`` warns; on 62 held-out ``two_obstacles`` goals × 4 arms at ±0.05, 12
        of the 15 misses were on the 10 goals rated fragile). A plan without a score
        (``scenarios=0``) is not rated robust.
        """
        score = self.stats.get('scenario_score')
        return bool(self.feasible and score is not None and score >= SETTINGS.scenario_good)

    def to_dict(self) -> dict:
        """JSON-ready dict (lists of floats)."""
        out = {}
        for k, v in self.__dict__.items():
            if isinstance(v, np.ndarray):
                out[k] = np.round(v.astype(float), 6).tolist()
            elif isinstance(v, (float, np.floating)):
                out[k] = float(v) if np.isfinite(v) else None
            else:
                out[k] = v
        return out


def check_goal(goal_mm: ArrayLike) -> np.ndarray:
    """The goal as a (3,) float array; ``ValueError`` unless three finite numbers."""
    try:
        g = np.asarray(goal_mm, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as e:
        raise ValueError(f'goal must be three finite numbers (mm), got {goal_mm!r}') from e
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ValueError(f'goal must be three finite numbers (mm), got {goal_mm!r}')
    return g


def plan_result(search: GoalSearch, spec: TaskSpec, goal: np.ndarray, t0: float,
                stages: list[str]) -> ReachPlan:
    """The :class:`ReachPlan` of ``search``: its best plan, else its closest tip (infeasible)."""
    n = search.model.n_stiffness
    stats = {'simulated_paths': search.n_sims, 'stages': stages,
             'robust': search.force_margin is not None,
             'scenario_score': search.scenario_score}
    if search.best is not None:
        dist, S, path, tip, mc, method = search.best
        stats['force_margin'] = (search.force_margin if search.force_margin is not None
                                 else force_margin(search.model, S, path))
        return ReachPlan(goal_mm=goal, task=spec.name, stiffness=S, tendon_path=path,
                         final_tip=tip, final_distance_mm=float(dist), min_clearance_mm=float(mc),
                         feasible=True, closest_tip=tip, solve_s=time.perf_counter() - t0,
                         method=method, stats=stats)
    if search.closest is None:   # nothing collision-free seen: the straight arm is
        p = search.model.params
        straight = search.model.straight(np.full(n, p.s_max))
        tip = straight.tip_position
        search.closest = (float(np.linalg.norm(tip - goal)), tip, np.full(n, p.s_max),
                          np.zeros((1, 3)), float('inf'))
    dist, tip, S, path, mc = search.closest
    return ReachPlan(goal_mm=goal, task=spec.name, stiffness=S, tendon_path=path,
                     final_tip=tip, final_distance_mm=float(dist), min_clearance_mm=float(mc),
                     feasible=False, closest_tip=tip, solve_s=time.perf_counter() - t0,
                     method='none', stats=stats)
