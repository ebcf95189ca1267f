"""Building the command guard in a thread, so that a node answers while its kernels load.

No rclpy. :class:`GuardLoader` builds a :class:`~origami_ros.guard.command_guard.CommandGuard`
(its module, numba and the model's kernels from the numba cache) in a daemon thread and runs one
filter call to load every kernel it uses; the node polls :meth:`GuardLoader.result` and sends no
command before it is there.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import numpy as np

__all__ = ['GuardLoader']


class GuardLoader:
    """The one-arm filter of a command guard, built in a daemon thread.

    Args:
        obstacles: the obstacles the shield avoids (anything ``box_arrays`` takes).
        n_modules: the arm's modules.
        step_limit_mm: the largest change of a tendon command per step, mm.
        d_max_mm: the top of the command range, mm.
        model: the guard's model (an arm file's), or None for the nominal one.
    """

    def __init__(self, obstacles: Any, n_modules: int, step_limit_mm: float, d_max_mm: float,
                 model: Any = None):
        self._future: Future = Future()
        args = (obstacles, n_modules, step_limit_mm, d_max_mm, model)

        def run() -> None:
            try:
                self._future.set_result(self._build(*args))
            except BaseException as e:
                self._future.set_exception(e)
        # a daemon thread (not a pool's): a process that stops meanwhile does not wait for it
        threading.Thread(target=run, name='guard', daemon=True).start()

    @staticmethod
    def _build(obstacles: Any, n: int, step: float, d_max: float,
               model: Any) -> tuple[Callable, float]:
        t0 = time.perf_counter()
        # lazy: numba and the guard's model kernels
        from origami_ros.guard.command_guard import CommandGuard  # noqa: PLC0415
        from origami_ros.guard.settings import load_guard_settings  # noqa: PLC0415
        shield, corrector = load_guard_settings()
        guard = CommandGuard(obstacles, n, shield=shield, corrector=corrector,
                             step_limit_mm=step, d_max_mm=d_max, model=model)
        S = np.full(3 * n, 1.0)
        eq = guard.model.solve(np.zeros(3), S)
        guard.filter_one(np.zeros(3), np.array([1.0, 0.0, 0.0]), eq.chords,
                         eq.tip_position, S, eq.tip_position + [1.0, 0.0, 0.0])
        return guard.filter_one, time.perf_counter() - t0

    def done(self) -> bool:
        """Whether the build has finished (built or failed)."""
        return self._future.done()

    def result(self, timeout: float | None = None) -> tuple[Callable, float]:
        """``(the one-arm filter, seconds the build took)``; raises what the build raised.

        Waits up to ``timeout`` s (None: until it is built).
        """
        return self._future.result(timeout)
