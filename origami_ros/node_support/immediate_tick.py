"""When a changed command is solved on arrival rather than at the next timer tick (no rclpy).

``sim_node`` (parameter ``immediate_command``) runs a tick as soon as a changed
``/tendon_command`` arrives, so the command-to-pose latency is the solve time rather than the
wait for the timer. :class:`ImmediateTicks` caps those extra ticks: one runs only when the last
one is at least ``min_interval`` periods ago (``immediate_min_interval``). With 1 a command
stream slightly faster than ``rate_hz`` (or at a random phase) waits for the timer about half
the time (up to one period); with 0.5 every command at least half a period after the previous
one is solved on arrival, and the node never ticks more than twice a period.
"""
from __future__ import annotations

import math

__all__ = ['ImmediateTicks']


class ImmediateTicks:
    """The cap on ticks run on a command's arrival (module docstring)."""

    def __init__(self) -> None:
        self.last = -math.inf       # monotonic time of the last immediate tick, s

    def allow(self, now: float, period_s: float, min_interval: float) -> bool:
        """Whether a tick may run now (and if so, count it as run).

        Args:
            now: monotonic time, s.
            period_s: the timer's period (``1 / rate_hz``), s.
            min_interval: the least gap to the last immediate tick, in periods.
        """
        if now - self.last >= min_interval * period_s:
            self.last = now
            return True
        return False
