"""A device emulator served on a pseudo-terminal, so a driver opens it like a USB serial port.

:class:`PtyDevice` opens ``os.openpty()``, puts the terminal in raw mode, and runs a thread that
feeds what the driver writes to the emulator's ``feed(data, now) -> reply bytes`` and calls its
``tick(now)`` at least every ``tick_s`` (the device's own clock: physics, its watchdog). The
driver opens :attr:`path`: a symlink (like ``/dev/serial/by-id/...``) to the current terminal,
so that :meth:`unplug` (the terminal is closed: the driver's next read or write fails with a port
error) can be undone by :meth:`replug` (a new terminal behind the same path).
"""
from __future__ import annotations

import os
import select
import threading
import time
import tty
from pathlib import Path
from typing import Protocol

__all__ = ['PtyDevice', 'Emulator']


class Emulator(Protocol):
    """What a :class:`PtyDevice` serves."""

    def feed(self, data: bytes, now: float) -> bytes:
        """Bytes from the host -> the reply bytes."""

    def tick(self, now: float) -> None:
        """Advance the device's own clock to ``now``."""


class PtyDevice:
    """Serve ``emulator`` on a pseudo-terminal reachable at ``link`` (see the module docstring).

    Args:
        emulator: the device (``feed``, ``tick``).
        link: the path the driver opens (a symlink, created or replaced).
        tick_s: longest time between two ``tick`` calls, s.
    """

    def __init__(self, emulator: Emulator, link: str | os.PathLike, tick_s: float = 0.005):
        self.emulator = emulator
        self.path = str(link)
        self.tick_s = float(tick_s)
        self._lock = threading.Lock()
        self._master = -1
        self._slave = -1
        self._stop = threading.Event()
        self.unplugged = False
        self.bytes_in = 0
        self.errors: list[str] = []
        self._open()
        self._thread = threading.Thread(target=self._run, name=f'pty:{Path(self.path).name}',
                                        daemon=True)
        self._thread.start()

    def _open(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        tmp = f'{self.path}.tmp{os.getpid()}'
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.path)
        self._master, self._slave = master, slave

    @property
    def tty_name(self) -> str:
        """The terminal behind :attr:`path` now."""
        return os.readlink(self.path)

    def unplug(self) -> None:
        """Pull the cable: close the terminal (the driver gets port errors)."""
        with self._lock:
            self.unplugged = True
            for fd in (self._master, self._slave):
                if fd >= 0:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            self._master = self._slave = -1

    def replug(self) -> None:
        """Plug it back in: a new terminal behind the same path."""
        with self._lock:
            if self._master < 0:
                self._open()
            self.unplugged = False

    def close(self) -> None:
        """Stop the thread, close the terminal and remove the link."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.unplug()
        try:
            os.unlink(self.path)
        except OSError:
            pass

    def _run(self) -> None:
        last_tick = 0.0
        while not self._stop.is_set():
            with self._lock:
                fd = self._master
            now = time.monotonic()
            if now - last_tick >= self.tick_s:
                try:
                    self.emulator.tick(now)
                except Exception as e:  # an emulator bug must not end the device
                    self._error(f'tick: {type(e).__name__}: {e}')
                last_tick = now
            if fd < 0:
                time.sleep(self.tick_s)
                continue
            try:
                r, _, _ = select.select([fd], [], [], self.tick_s)
            except (OSError, ValueError):
                continue
            if not r:
                continue
            try:
                data = os.read(fd, 4096)
            except BlockingIOError:
                continue
            except OSError:         # closed under us (unplug) or the driver hung up
                time.sleep(0.001)
                continue
            if not data:
                continue
            self.bytes_in += len(data)
            try:
                reply = self.emulator.feed(data, time.monotonic())
            except Exception as e:
                self._error(f'feed: {type(e).__name__}: {e}')
                reply = b''
            if reply:
                self._write(fd, reply)

    def _write(self, fd: int, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + 0.5
        while view and time.monotonic() < deadline:
            try:
                n = os.write(fd, view)
                view = view[n:]
            except BlockingIOError:
                select.select([], [fd], [], 0.01)
            except OSError:
                return

    def _error(self, text: str) -> None:
        if len(self.errors) < 100:
            self.errors.append(text)
