"""The robust stages: plans that keep a force and a clearance margin (no rclpy).

:func:`robust_search` refines the robust library's nearest entries on weaker motors and picks
the best-scored candidate (:func:`~origami_ros.design.scenarios.robust_choice`);
:func:`continuation` raises the force margin of a plain plan in steps. The planner's module
docstring ("Robust plans") describes both.
"""
from __future__ import annotations

import time

import numpy as np

from origami_ros.envs.tasks import TaskSpec
from origami_ros.model import ForwardModel

from .library import DesignLibrary
from .polish import polish, weak_model
from .scenarios import robust_choice
from .search import GoalSearch
from .settings import SETTINGS, PlannerSettings
from .tendon_paths import pad_paths, simulate_paths, waypoint_path

__all__ = ['continuation', 'robust_search']


def robust_search(goal: np.ndarray, spec: TaskSpec, model: ForwardModel, library: DesignLibrary,
                  n_starts: int, deadline: float, force_margin: float, clearance_mm: float,
                  seed: int = 0, scenarios: int | None = None,
                  st: PlannerSettings = SETTINGS) -> GoalSearch | None:
    """Robust stage from the library; None: none found.

    With ``scenarios`` > 0 the starts are refined until ``scenario_candidates`` of them are
    within ``TARGET_MM``, the converged candidates are polished in the order of their scenario
    scores, and a best score below ``scenario_good`` tries the next-nearest starts.

    Returns:
        The search on ``model`` whose ``best`` is the robust plan: no tendon stalled at its
        end, every step ``clearance_mm`` beyond the collision clearance.
    """
    scenarios = st.scenarios if scenarios is None else scenarios
    weak = weak_model(model, force_margin)
    n_first = max(n_starts, st.robust_starts)
    ranked = library.nearest(goal, n_first * (1 + (st.scenario_rounds - 1) * (scenarios > 0)))

    def round_of(idx: np.ndarray):
        ws = GoalSearch(goal, spec, weak, deadline, clearance_mm)
        ws.need = st.scenario_candidates if scenarios > 0 else 1
        S0 = library.stiffness[idx]
        # start from what the weaker motors achieve (a stalled tendon's command pulled back to
        # its achieved displacement, where its displacement moves the tip again)
        eq0, _, _ = simulate_paths(weak, S0, pad_paths([waypoint_path(d)
                                                       for d in library.displacement[idx]]))
        S, D, dist = ws.refine(S0, np.asarray(eq0.tendon_displacement), 'robust',
                               max_iter=st.robust_iter)
        ws.need = 1
        return ws, S, D, dist

    ws, S, D, dist = round_of(ranked[:n_first])
    if scenarios > 0:
        chosen = robust_choice(goal, spec, model, weak, ws, S, D, dist, deadline,
                               clearance_mm, seed, scenarios, st)
        # a fragile best: the next-nearest starts, the better-scored plan of the two rounds
        for r in range(1, st.scenario_rounds):
            if (chosen is not None and chosen.scenario_score >= st.scenario_good) or \
                    time.perf_counter() > deadline or len(ranked) <= r * n_first:
                break
            more = round_of(ranked[r * n_first:(r + 1) * n_first])
            other = robust_choice(goal, spec, model, weak, *more, deadline, clearance_mm,
                                  seed, scenarios, st)
            if other is not None and (chosen is None
                                      or other.scenario_score > chosen.scenario_score):
                other.n_sims += ws.n_sims
                chosen = other
        if chosen is not None:
            return chosen
    if not ws.done() and ws.time_left() > 0:
        order = np.argsort(dist)[:3]
        ws.waypoints(S[order], D[order], 'robust-waypoint')
    if ws.best is None:
        return None
    return polish(goal, spec, model, weak, ws.best, deadline, clearance_mm)


def continuation(goal: np.ndarray, spec: TaskSpec, model: ForwardModel, plain: GoalSearch,
                 deadline: float,
                 force_margin: float, clearance_mm: float,
                 st: PlannerSettings = SETTINGS) -> GoalSearch | None:
    """Robust stage from the plain plan: the force margin raised in steps.

    Each step re-solves the previous step's design on motors ``continuation_step`` weaker
    (straight paths; the clearance kept above ``clearance_mm`` or, if smaller, the previous
    plan's) and polishes it on ``model``.

    Returns:
        The search of the largest margin reached (``force_margin`` set), or None.
    """
    _, S, path, _, mc, _ = plain.best
    D = path[-1]
    out = None
    steps = np.arange(1, int(np.ceil(force_margin / st.continuation_step - 1e-9)) + 1)
    for k in steps:
        if time.perf_counter() > deadline:
            break
        m = min(force_margin, k * st.continuation_step)
        weak = weak_model(model, m)
        # a plain plan closer to a wall than clearance_mm: never closer than it (a plan that
        # gains force margin by passing closer to a wall meets the command guard's shield)
        clear = min(clearance_mm, 0.999 * max(mc, 0.0))
        ws = GoalSearch(goal, spec, weak, deadline, clear)
        eq0, _, _ = simulate_paths(weak, S[None], waypoint_path(D)[None])
        ws.refine(S[None], np.asarray(eq0.tendon_displacement), 'robust', max_iter=20)
        if ws.best is None:
            break
        polished = polish(goal, spec, model, weak, ws.best, deadline, clear)
        if polished is None:
            break
        out = polished
        _, S, path, _, mc, _ = ws.best
        D = path[-1]
    return out
