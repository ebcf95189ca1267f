"""Rate-limited warnings keyed by *what* went wrong, for any logger (no rclpy)."""
from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ['ThrottledLogger']


class ThrottledLogger:
    """Log at most once per ``period`` seconds per *key* (what went wrong), not per call site.

    ``logger.warning(..., throttle_duration_sec=...)`` throttles per call site, which would hide a
    second, different problem reported from the same line; this keys on a caller-chosen string
    (``'tendon_command/nan'``) and appends how many repeats were suppressed since the last
    message.

    Args:
        logger: an rclpy logger.
        period: shortest interval between two messages with the same key, s.
        clock: monotonic time source, s.
    """

    def __init__(self, logger: object, period: float = 2.0,
                 clock: Callable[[], float] = time.monotonic):
        self._logger = logger
        self.period = float(period)
        self._clock = clock
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def __call__(self, key: str, msg: str, level: str = 'warning',
                 period: float | None = None) -> bool:
        """Log ``msg`` unless ``key`` was logged less than ``period`` s ago.

        Args:
            key: what went wrong (messages with the same key are throttled together).
            msg: the message.
            level: ``warning``, ``info``, ``error`` or ``debug``.
            period: override of the throttling period, s.

        Returns:
            Whether the message was logged.

        Raises:
            ValueError: unknown level.
        """
        now = self._clock()
        per = self.period if period is None else period
        last = self._last.get(key)
        if last is not None and now - last < per:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False
        n = self._suppressed.pop(key, 0)
        if n:
            msg = f'{msg} ({n} similar suppressed in the last {now - last:.1f} s)'
        self._last[key] = now
        # one call site per severity: rclpy refuses a call site whose severity changes
        if level in ('warning', 'warn'):
            self._logger.warning(msg)
        elif level == 'info':
            self._logger.info(msg)
        elif level == 'error':
            self._logger.error(msg)
        elif level == 'debug':
            self._logger.debug(msg)
        else:
            raise ValueError(f'unknown log level {level!r}')
        return True

    warn = __call__

    def info(self, key: str, msg: str, period: float | None = None) -> bool:
        """:meth:`__call__` at level info."""
        return self(key, msg, 'info', period)

    def error(self, key: str, msg: str, period: float | None = None) -> bool:
        """:meth:`__call__` at level error."""
        return self(key, msg, 'error', period)
