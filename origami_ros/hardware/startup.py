"""Opening the real arm for ``hardware_node``, and the thread that runs its devices (no rclpy).

:func:`open_arm` checks the node's parameters (ports, arm file), waits for the ports and starts a
:class:`~origami_ros.hardware.arm.HardwareArm` (registers, torque, homing);
:class:`DeviceLoop` runs one period of the devices every ``1 / rate_hz`` s in its own thread (as
ros2_control's hardware loop): the watchdogs of the servos and the board are fed whatever the
executor is doing.
"""
from __future__ import annotations

import dataclasses
import os
import threading
import time
from collections.abc import Callable
from typing import Any

from origami_ros.calibration.arm_file import load_arm
from origami_ros.hardware.arm import HardwareArm, StartError
from origami_ros.hardware.config import HardwareConfig, load_hardware_config
from origami_ros.node_support.process import StartupError

__all__ = ['open_arm', 'DeviceLoop']


def open_arm(p: Any) -> tuple[HardwareConfig, HardwareArm, str]:
    """The configured, started arm of ``hardware_node``'s parameters ``p``.

    Returns:
        ``(the hardware configuration as configured, the started arm, its start-up summary)``;
        the arm runs a copy of the configuration with ``tracker_required`` applied.

    Raises:
        StartupError: a port or the arm file missing, an arm file for another arm, a device
            that refuses to start (the text says which).
    """
    missing = [f'-p {k}:=...' for k in ('servo_port', 'heater_port', 'arm_config')
               if not getattr(p, k)]
    if missing:
        raise StartupError(f'hardware_node refuses to start without {", ".join(missing)} '
                           f'(nothing touches hardware by default; the nominal arm file is '
                           f'config/arm/nominal.yaml)')
    try:
        hw = load_hardware_config(p.hardware_config or None).with_ports(p.servo_port,
                                                                       p.heater_port)
        arm = load_arm(p.arm_config)
    except (ValueError, OSError) as e:
        raise StartupError(f'hardware_node: {e}') from None
    if arm.n_modules != p.n_modules:
        raise StartupError(f'hardware_node: the arm file {p.arm_config} has '
                           f'{arm.n_modules} modules, n_modules is {p.n_modules}')
    deadline = time.monotonic() + p.port_wait_s
    while p.port_wait_s > 0 and time.monotonic() < deadline and not all(
            os.path.exists(x) for x in (p.servo_port, p.heater_port)):
        time.sleep(0.1)
    run_hw = hw
    if p.tracker_required:
        run_hw = dataclasses.replace(hw, tracker=dataclasses.replace(hw.tracker, required=True))
    try:
        arm_obj = HardwareArm(run_hw, arm, home=p.home)
        summary = arm_obj.start()
    except StartError as e:
        raise StartupError(f'hardware_node: {e}') from None
    return hw, arm_obj, summary


class DeviceLoop:
    """``tick()`` every ``period()`` s in a daemon thread, or at once after :meth:`wake`.

    Args:
        tick: one period of the devices (called under :attr:`lock`).
        period: the current period, s (read every period: ``rate_hz`` may change).
        on_error: called with an exception a period raised (the loop goes on).
    """

    def __init__(self, tick: Callable[[], None], period: Callable[[], float],
                 on_error: Callable[[Exception], None]):
        self.lock = threading.RLock()
        self._tick, self._period, self._on_error = tick, period, on_error
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='hardware_node:devices',
                                        daemon=True)
        self._thread.start()

    def wake(self) -> None:
        """Run the next period now (a command to write at once)."""
        self._wake.set()

    def stop(self, timeout: float = 2.0) -> None:
        """End the loop and wait for it (at most ``timeout`` s)."""
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=timeout)

    def _run(self) -> None:
        try:      # the device loop is the node's real-time part (best effort, as ros2_control)
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), -5)
        except (OSError, AttributeError):
            pass
        nxt = time.monotonic()
        while not self._stop.is_set():
            woke = self._wake.wait(timeout=max(0.0, nxt - time.monotonic()))
            self._wake.clear()
            if self._stop.is_set():
                break
            try:
                with self.lock:
                    self._tick()
            except Exception as e:  # never end the device thread
                self._on_error(e)
            period = self._period()
            now = time.monotonic()
            nxt = now + period if woke else max(nxt + period, now)
