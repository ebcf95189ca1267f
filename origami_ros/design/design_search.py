"""Design search: CMA-ES on a fragile plan's design for a better scenario score (no rclpy).

The planner's module docstring ("Design search") gives the reason; :func:`design_search` is
the stage.
"""
from __future__ import annotations

import time

import cma
import numpy as np

from .scenarios import scenario_scores
from .search import GoalSearch, design_bounds
from .settings import SETTINGS, PlannerSettings
from .tendon_paths import simulate_paths, waypoint_path

__all__ = ['design_search']


def design_search(search: GoalSearch, seed: int, scenarios: int, budget_s: float,
                  deadline: float, st: PlannerSettings = SETTINGS) -> bool:
    """CMA-ES on the design of a fragile plan for a better scenario score.

    Each candidate design keeps the plan's final command as the start of a Levenberg-Marquardt
    polish of ``D`` alone on the nominal model (straight path, the search's clearance); the
    candidates within ``scenario_tol_mm`` are scored with :func:`scenario_scores` (the others
    are ranked by their distance), and the best-scored one replaces the plan if it scores
    higher and is feasible with the same clearance. Stops at a perfect score, at ``budget_s``,
    at the deadline, or once ``design_search_patience`` generations in a row (0: never) have
    scored no candidate above both the plan's score and every earlier candidate's.

    Returns:
        True when the plan was replaced.
    """
    _, S0, path0, _, _, _ = search.best
    spec, model, goal = search.task, search.model, search.goal
    D0 = path0[-1]
    if search.scenario_score is None:
        search.scenario_score = float(scenario_scores(model, S0[None], D0[None], goal, spec,
                                                      seed, n=scenarios)[0])
    if search.scenario_score >= st.scenario_good:
        return False
    end = min(deadline, time.perf_counter() + budget_s)
    p = model.params
    lo, hi = design_bounds(model)        # an arm file's joints: what they can reach
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    x0 = (S0 - mid) / half
    es = cma.CMAEvolutionStrategy(np.zeros(model.n_stiffness), st.design_search_sigma,
                                  {'popsize': st.design_search_pop, 'seed': seed + 1,
                                   'verbose': -9, 'bounds': [-1.0, 1.0]})
    best = None                                    # (score, S, D)
    still = 0                                      # generations in a row without a better score
    while time.perf_counter() < end and not es.stop():
        if 0 < st.design_search_patience <= still:
            break
        X = np.asarray(es.ask())
        S = np.clip(mid + half * np.clip(x0 + X, -1.0, 1.0), lo, hi)
        ws = GoalSearch(goal, spec, model, end, search.min_clearance_mm)
        ws.need = len(S)                           # polish every candidate
        S_r, D_r, dist = ws.refine(S, np.repeat(D0[None], len(S), axis=0), 'design-search',
                                   free_s=False)
        search.n_sims += ws.n_sims
        ok = np.isfinite(dist) & (dist < st.scenario_tol_mm)
        score = np.full(len(S), -1.0)
        if ok.any():
            score[ok] = scenario_scores(model, S_r[ok], D_r[ok], goal, spec, seed, n=scenarios)
        es.tell(list(X), list(-score + np.where(ok, 0.0, np.minimum(np.nan_to_num(
            dist, nan=100.0, posinf=100.0), 100.0) / 100.0)))
        i = int(np.argmax(score))
        still += 1
        if ok[i] and score[i] > max(search.scenario_score,
                                    best[0] if best is not None else -1.0):
            still = 0
        if ok[i] and (best is None or score[i] > best[0]):
            best = (float(score[i]), S_r[i].copy(), D_r[i].copy())
            if best[0] >= 1.0:
                break
    if best is None or best[0] <= search.scenario_score:
        return False
    path = waypoint_path(best[2])
    eq, mc, conv = simulate_paths(model, best[1][None], path[None], spec.obstacles,
                                  p.clearance)
    d = float(np.linalg.norm(eq.tip_position[0] - goal))
    if not (conv[0] and mc[0] > search.min_clearance_mm and d < spec.success_mm):
        return False
    search.best = (d, best[1], path, eq.tip_position[0].copy(), float(mc[0]), 'design-search')
    search.scenario_score = best[0]
    search.force_margin = None
    return True
