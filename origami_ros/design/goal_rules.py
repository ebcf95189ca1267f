"""The one rule for a goal given at run time (``docs/goals.md``), before anything is planned.

Used by ``origami-reach``, ``origami-bringup --goals`` and ``policy_node``'s ``/goal_pose`` (and
its ``goal`` parameter), so the three say and do the same for the same goal (no rclpy):

* **in the goal region** (the task's ``goal_region`` box, ``config/tasks.yaml``: where the
  any-goal policy was trained): planned and driven.
* **outside the goal region, inside the workspace**: said at once (a warning naming the region),
  then planned and driven all the same: the planner may well find a design, but the policy
  never saw such a goal in training and may miss it (a goal at (100, 100, 50) mm was missed by
  33 mm). The result carries ``in_goal_region: false``.
* **outside the workspace** (farther from the base centre than the straight arm's tip plus 5 %,
  or below the base plate, z < 0): no tip can ever be there. Refused at once, nothing planned
  or moved, with the closest reachable point known: the nearest tip of the task's shipped
  design library (seeded collision-free designs whose simulated tips cover the goal region and
  its surroundings; :mod:`origami_ros.design.library`), or the workspace's nearest point when
  there is no library.

Goals inside the workspace that no design reaches are found by the planner (its time limit)
and refused then, with the closest point the planner found.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ['GoalVerdict', 'check_run_time_goal', 'workspace_radius_mm']

#: module height 37.5 mm per module plus the 1.5 mm tip, with a 5 % margin (rigid links)
MODULE_MM, TIP_MM, MARGIN = 37.5, 1.5, 1.05


def workspace_radius_mm(n_modules: int) -> float:
    """The tip never lies farther than this from the base centre (0, 0, 0), mm."""
    return MARGIN * (MODULE_MM * int(n_modules) + TIP_MM)


@dataclass(frozen=True)
class GoalVerdict:
    """What happens to a goal (module docstring).

    Attributes:
        goal_mm: (3,) the goal, mm.
        verdict: ``in_region``, ``outside_region`` or ``unreachable``.
        message: one sentence for the user: what is wrong and what will happen ('' in region).
        closest_tip_mm: (3,) closest reachable point known (``unreachable`` only), else None.
    """

    goal_mm: np.ndarray
    verdict: str
    message: str = ''
    closest_tip_mm: np.ndarray | None = None

    @property
    def refused(self) -> bool:
        """Refused at once (nothing planned, nothing moves)."""
        return self.verdict == 'unreachable'

    @property
    def in_goal_region(self) -> bool:
        """Inside the region the policy was trained for."""
        return self.verdict == 'in_region'

    def fields(self) -> dict:
        """The JSON fields every front end reports (``in_goal_region``, ``warning`` / ...)."""
        out: dict = {'in_goal_region': self.in_goal_region}
        if self.verdict == 'outside_region':
            out['warning'] = self.message
        if self.refused:
            out.update(reason='outside_workspace', message=self.message,
                       closest_tip_mm=np.round(self.closest_tip_mm, 3).tolist(),
                       closest_distance_mm=round(float(np.linalg.norm(
                           self.closest_tip_mm - self.goal_mm)), 3))
        return out


_TIPS: dict = {}


def _library_tips(task: str, n_modules: int) -> np.ndarray | None:
    """The tips of the shipped design library (read with numpy alone: no planner, no kernels)."""
    key = (task, int(n_modules))
    if key not in _TIPS:
        from pathlib import Path  # noqa: PLC0415
        p = Path(__file__).resolve().parent / 'data' / f'{task}_n{int(n_modules)}.npz'
        _TIPS[key] = None
        if p.is_file():
            with np.load(p) as z:
                _TIPS[key] = z['tip'].astype(np.float64)
    return _TIPS[key]


def _closest_known(goal: np.ndarray, task: str, n_modules: int, radius: float) -> np.ndarray:
    tips = _library_tips(task, n_modules)
    if tips is not None and len(tips):
        return tips[int(np.argmin(np.linalg.norm(tips - goal, axis=1)))].copy()
    g = goal.copy()                     # no library: the workspace's nearest point
    g[2] = max(g[2], 0.0)
    r = float(np.linalg.norm(g))
    return g * (radius / r) if r > radius else g


def check_run_time_goal(goal_mm: np.ndarray, spec: object, fmt: str = 'mm') -> GoalVerdict:
    """The verdict for ``goal_mm`` (3,) mm on task ``spec`` (a ``TaskSpec``).

    Args:
        goal_mm: the goal, mm (finite; callers check the numbers first).
        spec: the task (``goal_region``, ``n_modules``, ``name``).
        fmt: unit of the positions in the message, ``mm`` or ``m`` (ROS nodes speak metres).
    """
    g = np.asarray(goal_mm, dtype=np.float64).reshape(3)
    scale = 1e-3 if fmt == 'm' else 1.0

    def pos(v: np.ndarray) -> str:
        return f'{np.round(np.asarray(v) * scale, 4 if fmt == "m" else 1).tolist()} {fmt}'

    radius = workspace_radius_mm(spec.n_modules)
    r = float(np.linalg.norm(g))
    if r > radius or g[2] < 0.0:
        c = _closest_known(g, spec.name, spec.n_modules, radius)
        where = (f'{r:.1f} mm from the base centre, beyond the {radius:.1f} mm the tip can reach'
                 if r > radius else f'below the base plate (z = {g[2]:g} mm < 0)')
        return GoalVerdict(g, 'unreachable',
                           f'goal {pos(g)} is outside the workspace ({where}): refused, nothing '
                           f'is planned or moved; the closest reachable point known is '
                           f'{pos(c)} ({np.linalg.norm(c - g):.1f} mm away)', c)
    reg = spec.goal_region
    if reg is not None and not reg.contains(g):
        box = ', '.join(f'{a} in [{lo * scale:g}, {hi * scale:g}]'
                        for a, lo, hi in zip('xyz', reg.lo, reg.hi))
        return GoalVerdict(g, 'outside_region',
                           f'goal {pos(g)} is outside the goal region the {spec.name} policy '
                           f'was trained for ({box} {fmt}): it is planned and driven all the '
                           f'same, but the policy may miss it')
    return GoalVerdict(g, 'in_region')
