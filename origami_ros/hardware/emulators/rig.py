"""The whole emulated lab bench: one arm, its servo bus and heater board on pseudo-terminals.

:class:`EmulatedRig` builds an :class:`~origami_ros.hardware.emulators.world.EmulatedArm` from an
arm file, serves a :class:`ServoBusEmulator` and a :class:`HeaterBoardEmulator` on two
:class:`PtyDevice` links in ``directory`` (``servo_bus`` and ``heater_board``: the paths the
hardware backend is given as its ports), gives the tracker's pose in the tracker's frame, and
injects / repairs the faults of :data:`origami_ros.hardware.faults.FAULTS` by name. No rclpy:
the ``device_emulators`` node publishes the tracker and takes injections over ROS.
"""
from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from origami_ros.calibration.arm_file import ArmFile, load_arm
from origami_ros.hardware.config import HardwareConfig, load_hardware_config
from origami_ros.hardware.emulators.heater_board import HeaterBoardEmulator
from origami_ros.hardware.emulators.pty_device import PtyDevice
from origami_ros.hardware.emulators.servo_bus import ServoBusEmulator
from origami_ros.hardware.emulators.world import EmulatedArm
from origami_ros.hardware.faults import BY_NAME

__all__ = ['EmulatedRig']


class EmulatedRig:
    """See the module docstring.

    Args:
        arm: the emulated ("true") arm (default: the nominal arm file).
        hw: the hardware configuration the emulators are built to (IDs, geometry, tracker
            transform); default ``config/hardware.yaml``.
        directory: where the port links go (default: a new temporary directory).
        tau: the heaters' closed-loop time constant, s (default: the arm file's).
        seed: the sensor noise's seed.
    """

    def __init__(self, arm: ArmFile | None = None, hw: HardwareConfig | None = None,
                 directory: str | os.PathLike | None = None, tau: float | None = None,
                 seed: int = 0):
        self.arm = arm or load_arm()
        self.hw = hw or load_hardware_config()
        self.dir = Path(directory or tempfile.mkdtemp(prefix='origami-emulated-'))
        self.dir.mkdir(parents=True, exist_ok=True)
        self.world = EmulatedArm(self.arm, seed=seed)
        self.servo = ServoBusEmulator(self.world, self.hw.servo_bus)
        self.heater = HeaterBoardEmulator(self.world, tau=tau)
        self.servo_dev = PtyDevice(self.servo, self.dir / 'servo_bus')
        self.heater_dev = PtyDevice(self.heater, self.dir / 'heater_board')
        self.tracker_on = True
        self.injected: dict | None = None
        tr = self.hw.tracker
        self._R = Rotation.from_quat(np.asarray(tr.rotation_xyzw, float))
        self._t = np.asarray(tr.translation_m, float)

    @property
    def servo_port(self) -> str:
        """The servo bus's port path."""
        return self.servo_dev.path

    @property
    def heater_port(self) -> str:
        """The heater board's port path."""
        return self.heater_dev.path

    def hardware_config(self) -> HardwareConfig:
        """The configuration with this rig's ports."""
        return self.hw.with_ports(self.servo_port, self.heater_port)

    def tracker_pose(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The tip in the tracker's frame (position m, quaternion xyzw), None while dropped."""
        if not self.tracker_on:
            return None
        p_mm, R = self.world.measured_tip()
        inv = self._R.inv()
        p = inv.apply(p_mm * 1e-3 - self._t)
        q = (inv * Rotation.from_matrix(R)).as_quat(canonical=True)
        return p, q

    def inject(self, name: str) -> dict:
        """Inject a fault of the table by name; what was done (with ``wall`` time)."""
        spec = BY_NAME.get(name)
        if spec is None:
            raise ValueError(f'unknown fault {name!r}; `origami-bringup --fault help` lists them')
        wall = time.time()          # before the act: the host may see it at once (unplug)
        if spec.device == 'servo':
            self.servo.inject(spec.action, spec.target or None)
        elif spec.device == 'servo_port':
            self.servo_dev.unplug()
        elif spec.device == 'heater':
            self.heater.inject(spec.action, spec.target)
        elif spec.device == 'tracker':
            self.tracker_on = False
        self.injected = {'fault': name, 'device': spec.device, 'action': spec.action,
                         'target': spec.target, 'wall': wall}
        return self.injected

    def repair(self) -> None:
        """A person fixed the fault: every device healthy again (a rebooted servo stays so)."""
        self.servo.repair()
        self.heater.repair()
        self.servo_dev.replug()
        self.tracker_on = True
        self.injected = None

    def close(self) -> None:
        """Close the port(s) and stop what this object started."""
        self.servo_dev.close()
        self.heater_dev.close()
