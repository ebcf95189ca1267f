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

    time_limit_s: float = 10.0
    n_starts: int = 6
    force_margin: float = 0.2
    clearance_margin_mm: float = 1.0
    plain_clearance_mm: float = 0.5
    scenarios: int = 8
    design_search_s: float = 6.0
    robust_time_share: float = 0.5
    robust_starts: int = 16
    robust_iter: int = 40
    continuation_step: float = 0.05
    scenario_rel: float = 0.10
    scenario_abs: float = 0.05
    scenario_tol_mm: float = 2.0
    scenario_clearance_mm: float = 0.5
    scenario_iter: int = 5
    scenario_candidates: int = 3
    scenario_scored: int = 6
    scenario_good: float = 0.75
    scenario_rounds: int = 2
    design_search_sigma: float = 0.3
    design_search_pop: int = 12


def load_planner_settings(values: dict | None = None) -> PlannerSettings:
    """Settings from ``values`` (default: ``config/planner.yaml``).

    Raises:
        ValueError: an unknown key, or a value of the wrong type or out of range.
    """
    cfg = load_config('planner') if values is None else dict(values)
    known = {f.name: f for f in fields(PlannerSettings)}
    bad = sorted(set(cfg) - set(known))
    if bad:
        raise ValueError(f'planner.yaml: unknown settings {bad}')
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
