"""The planner's clock in CPU seconds (``--cpu-clock`` of ``scene_eval`` and ``bench_design``).

:func:`use_cpu_clock` swaps the ``time`` module of the planner's stage modules for one whose
``perf_counter`` is this process's CPU time, so that the planner's time limits and reported
times count CPU seconds: on a loaded machine a wall-clock limit measures the load, not the
planner (``docs/scenes.md``). For measurement scripts only; a node never does this.
"""
from __future__ import annotations

import time

__all__ = ['use_cpu_clock', 'planner_clock_is_cpu']


def planner_clock_is_cpu() -> bool:
    """Whether :func:`use_cpu_clock` is in force."""
    from . import planner  # noqa: PLC0415

    return planner.time is _CpuClock


class _CpuClock:
    """Stands in for the ``time`` module in the planner: ``perf_counter`` is CPU time."""

    perf_counter = staticmethod(time.process_time)
    process_time = staticmethod(time.process_time)
    monotonic = staticmethod(time.monotonic)
    sleep = staticmethod(time.sleep)
    time = staticmethod(time.time)


def use_cpu_clock() -> None:
    """Make the planner's deadlines and times count CPU seconds (module docstring)."""
    from . import design_search, plan, planner, polish, robust, scenarios, scene_plan, search  # noqa: PLC0415

    planner.time = search.time = scene_plan.time = _CpuClock
    robust.time = scenarios.time = design_search.time = polish.time = plan.time = _CpuClock
