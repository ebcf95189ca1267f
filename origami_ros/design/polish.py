"""A plan found on weaker motors, commanded on the real ones; the force margin (no rclpy).

The robust stages (:mod:`origami_ros.design.robust`) search on a model whose force limit is
``(1 - margin)`` of the real one (:func:`weak_model`); :func:`polish` turns such a plan into one
on the real motors with every tendon taut below the margin, and :func:`force_margin` measures
the margin a plan keeps.
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from origami_ros.envs.tasks import TaskSpec
from origami_ros.model import ForwardModel
from origami_ros.model.solver import STALL

from .search import GoalSearch
from .tendon_paths import simulate_paths

__all__ = ['force_margin', 'polish', 'weak_model']


def force_margin(model: ForwardModel, S: np.ndarray, path: np.ndarray) -> float:
    """``1 - max tension / force limit`` at the end of ``path`` (K, 3) for design ``S``.

    0 when a tendon stalls there (its tension is the force limit).
    """
    eq, _, _ = simulate_paths(model, S[None], path[None])
    if np.any(eq.mode[0] == STALL):
        return 0.0
    return float(1.0 - eq.tendon_tension[0].max() / model.params.force_limit)


def weak_model(model: ForwardModel, margin: float) -> ForwardModel:
    """``model`` with the force limit lowered to ``(1 - margin)`` of its own."""
    p = model.params
    weak = ForwardModel(n_modules=model.n,
                        params=replace(p, force_limit=p.force_limit * (1.0 - margin)))
    weak.design_range = getattr(model, 'design_range', None)    # (an arm file's joints)
    return weak


def polish(goal: np.ndarray, spec: TaskSpec, model: ForwardModel, weak: ForwardModel, best: tuple,
           deadline: float, clearance_mm: float) -> GoalSearch | None:
    """A plan found on the weaker motors, commanded on the real ones.

    The command becomes what the weaker motors achieved (every tendon taut there, tension <=
    the weaker force limit), then ``D`` alone is polished on ``model``.

    Args:
        goal: (3,) mm.
        spec: the task.
        model: the real model.
        weak: the model of the weaker motors the plan was found on.
        best: the plan, a :attr:`GoalSearch.best` tuple of a search on ``weak``.
        deadline: ``time.perf_counter()`` deadline (the polish gets at least 0.5 s).
        clearance_mm: path margin beyond the collision clearance, mm.

    Returns:
        The search on ``model`` holding the plan, with ``force_margin`` set; None when the
        polished plan is not feasible or a tendon stalls at its end.
    """
    _, S_w, path_w, _, _, _ = best
    eq_w, _, _ = simulate_paths(weak, S_w[None], path_w[None])
    d_a = np.asarray(eq_w.tendon_displacement)
    ns = GoalSearch(goal, spec, model, max(deadline, time.perf_counter() + 0.5), clearance_mm)
    ns.refine(S_w[None], d_a, 'robust', free_s=False)
    if not ns.done():
        ns.waypoints(S_w[None], d_a, 'robust-waypoint')
    if ns.best is None:
        return None
    margin = force_margin(model, ns.best[1], ns.best[2])
    if margin <= 0.0:          # the polish pulled a tendon into stall: not robust
        return None
    ns.force_margin = margin
    return ns
