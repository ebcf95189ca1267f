"""A node process's start and end without rclpy: start-up errors, signals that only set a flag."""
from __future__ import annotations

import signal
from typing import Any

__all__ = ['StartupError', 'ShutdownFlag', 'RaiseOnSignal']


class StartupError(RuntimeError):
    """A configuration error found while a node starts; :func:`run_node` prints it and exits 2."""


class _SignalHandlers:
    """SIGINT / SIGTERM handlers installed for a while (main thread only; elsewhere a no-op)."""

    def __init__(self) -> None:
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def install(self) -> _SignalHandlers:
        """Install the handlers (main thread only); returns self."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handler)
            except (ValueError, OSError):  # not the main thread
                pass
        return self

    def restore(self) -> None:
        """Put the previous handlers back."""
        for sig, old in self._old.items():
            try:
                signal.signal(sig, old)
            except (ValueError, OSError):  # pragma: no cover
                pass
        self._old.clear()

    def __enter__(self) -> _SignalHandlers:
        return self.install()

    def __exit__(self, *exc: object) -> bool:
        self.restore()
        return False


class ShutdownFlag(_SignalHandlers):
    """SIGINT / SIGTERM handlers that only set a flag; the spin loop checks it.

    rclpy's own handler shuts the context down from inside the signal, while a timer may be
    publishing (``publisher's context is invalid``) and a second Ctrl-C (the terminal's and
    ``ros2 launch``'s) lands inside ``destroy_node``. With this flag the loop ends at its next
    wake-up, the node is destroyed while the context is still valid, and every later signal is
    ignored. Handlers can only be installed from the main thread; elsewhere this is a no-op.
    """

    def __init__(self) -> None:
        super().__init__()
        self.signum: int | None = None

    def _handler(self, signum: int, frame: Any) -> None:
        if self.signum is None:
            self.signum = signum

    def __bool__(self) -> bool:
        return self.signum is not None


class RaiseOnSignal(_SignalHandlers):
    """SIGINT / SIGTERM raise ``KeyboardInterrupt`` once; later ones are ignored (teardown).

    For a process that runs the nodes in its own loop (``origami-bringup``): the interrupt ends
    the loop where it is, and the nodes are destroyed in order while the context is still valid.
    """

    def __init__(self) -> None:
        super().__init__()
        self.hit = False

    def _handler(self, signum: int, frame: Any) -> None:
        if self.hit:
            return
        self.hit = True
        raise KeyboardInterrupt

    def quiet(self) -> None:
        """From now on every signal is ignored (the nodes are being destroyed)."""
        self.hit = True
