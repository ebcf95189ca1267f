"""Latest value, receive time and update count of each named input (no rclpy)."""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

__all__ = ['InputTracker']


class InputTracker:
    """Latest value, receive time and update count of each named input."""

    def __init__(self, names: Sequence[str]):
        self.names = list(names)
        self.values: dict[str, object] = {}
        self.times: dict[str, float] = {}
        self.counts: dict[str, int] = dict.fromkeys(self.names, 0)

    def update(self, name: str, value: object, t: float) -> None:
        """Input ``name`` received ``value`` at ``t`` s."""
        self.values[name] = value
        self.times[name] = float(t)
        self.counts[name] = self.counts.get(name, 0) + 1

    def get(self, name: str) -> Any:
        """The latest value of ``name`` (None before the first)."""
        return self.values.get(name)

    def age(self, name: str, now: float) -> float:
        """Seconds since ``name`` was last received (infinity: never)."""
        t = self.times.get(name)
        return math.inf if t is None else now - t

    def stale(self, now: float, timeout: float, names: Sequence[str] | None = None) -> list[str]:
        """Descriptions of the inputs that are missing or older than ``timeout`` s.

        Of ``names`` (default all); empty when all are fresh.
        """
        out = []
        for n in (self.names if names is None else names):
            a = self.age(n, now)
            if math.isinf(a):
                out.append(f'{n} never received')
            elif a > timeout:
                out.append(f'{n} is {a:.2f} s old')
        return out

    def snapshot(self) -> dict[str, int]:
        """The update counts now (for :meth:`updates_since`)."""
        return dict(self.counts)

    def updates_since(self, snap: dict[str, int], names: Sequence[str]) -> int:
        """Smallest number of updates of ``names`` since ``snap``."""
        return min(self.counts.get(n, 0) - snap.get(n, 0) for n in names)


# ------------------------------------------------------------------------------------------
# controller
