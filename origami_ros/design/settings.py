"""Settings of the inverse-design planner, read from ``config/planner.yaml`` (no rclpy).

:class:`PlannerSettings` holds every number the planner's stages use (the file comments each);
:data:`SETTINGS` is the shipped file's, loaded once on import.
"""
from __future__ import annotations

from dataclasses import dataclass, fields

from origami_ros.locate import load_config

__all__ = ['PlannerSettings', 'SETTINGS', 'load_planner_settings']


@dataclass(frozen=True)
class PlannerSettings:
    """The planner's settings (``config/planner.yaml`` documents each field)."""

    time_limit_s: float
    n_starts: int
    force_margin: float
    clearance_margin_mm: float
    plain_clearance_mm: float
    scenarios: int
    design_search_s: float
    robust_time_share: float
    robust_starts: int
    robust_iter: int
    continuation_step: float
    scenario_rel: float
    scenario_abs: float
    scenario_tol_mm: float
    scenario_clearance_mm: float
    scenario_iter: int
    scenario_candidates: int
    scenario_scored: int
    scenario_good: float
    scenario_rounds: int
    design_search_sigma: float
    design_search_pop: int
    design_search_patience: int
    cma_tolx: float
    cma_patience: int
    cma_local_mm: float
    cma_local_sigma: float


def load_planner_settings(values: dict | None = None) -> PlannerSettings:
    """``config/planner.yaml``'s settings, with ``values`` in place of the file's where given.

    The file is the one place the settings' values are written (the class has no defaults).

    Raises:
        ValueError: an unknown or missing key, or a value of the wrong type or out of range.
    """
    cfg = {**load_config('planner'), **(values or {})}
    known = {f.name: f for f in fields(PlannerSettings)}
    bad = sorted(set(cfg) - set(known))
    if bad:
        raise ValueError(f'planner.yaml: unknown settings {bad}')
    missing = sorted(set(known) - set(cfg))
    if missing:
        raise ValueError(f'planner.yaml: settings missing {missing}')
    out = {}
    for k, v in cfg.items():
        want = int if known[k].type == 'int' else float
        if isinstance(v, bool) or not isinstance(v, (int, float)) or \
                (want is int and int(v) != v) or not v >= 0:
            raise ValueError(f'planner.yaml: {k} must be a number >= 0'
                             f'{" (whole)" if want is int else ""}, got {v!r}')
        out[k] = want(v)
    s = PlannerSettings(**out)
    if not (0.0 <= s.force_margin < 1.0 and 0.0 < s.robust_time_share <= 1.0
            and s.continuation_step > 0.0 and 0.0 <= s.scenario_good <= 1.0
            and s.time_limit_s > 0.0 and min(s.n_starts, s.robust_starts, s.scenario_rounds,
                                              s.scenario_candidates, s.scenario_scored,
                                              s.design_search_pop) >= 1):
        raise ValueError(f'planner.yaml: a setting is out of range: {s}')
    return s


SETTINGS = load_planner_settings()
