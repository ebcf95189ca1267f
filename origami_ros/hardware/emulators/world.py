"""The physical arm behind the device emulators: tendons, joints, heaters, tip. No rclpy.

One :class:`EmulatedArm` is shared by the servo-bus emulator (which sets the motors' pull and
reads the tendon displacements and tensions), the heater-board emulator (which sets the joint
temperatures) and the tracker emulator (which reads the tip). Its physics is an arm file's
(:func:`origami_ros.calibration.arm_file.load_arm`): the forward model of that arm, the
thermoplastic curve times its ``stiffness_scale``, its ``tendon_offset_mm``, and the
measurement noise of its ``sensors`` block for the tracker and thermistors.

A motor's *pull* is where its encoder says the tendon is, measured from the tendon's true zero
(which the host does not know until it has homed): a negative pull is slack tendon (no tension,
the arm does not feel it), a positive one goes into the model as ``D = pull + tendon_offset``.
When the model stalls the tendon at the force limit (or the servo's current limit, if lower),
the motor stalls there too: its present position is the achieved displacement, not the goal.
Thread-safe (one lock); the equilibrium is solved again only when the pull or the stiffness
changed (by more than 1e-9 mm / 1e-4).
"""
from __future__ import annotations

import dataclasses
import threading
from typing import Any

import numpy as np

from origami_ros.calibration.arm_file import ArmFile, load_arm

__all__ = ['EmulatedArm']


class EmulatedArm:
    """See the module docstring.

    Args:
        arm: the arm file (default: the nominal arm).
        ambient: ambient temperature, degC (default: the arm's thermal ``ambient``).
        seed: seed of the sensor noise.
    """

    def __init__(self, arm: ArmFile | None = None, ambient: float | None = None, seed: int = 0):
        self.arm = arm or load_arm()
        self.n = self.arm.n_modules
        self.thermal = self.arm.thermal_params()
        self.ambient = float(self.thermal.ambient if ambient is None else ambient)
        self.model = self.arm.forward_model()
        self._models = {float(self.model.params.force_limit): self.model}
        self.force_limit = float(self.model.params.force_limit)
        self._scale = np.asarray(self.arm.stiffness_scale, float)
        self.temperature = np.full(3 * self.n, self.ambient)
        self.pull_mm = np.zeros(3)
        self.rng = np.random.default_rng(seed)
        self.lock = threading.RLock()
        # the heater board's plant has its own lock: a solve (under ``lock``) never delays it
        self.temp_lock = threading.Lock()
        self._eq = None
        self._solved_for: tuple | None = None
        self.solves = 0
        self.equilibrium()          # load the model's kernels now, not inside a device's reply

    # inputs ---------------------------------------------------------------------------------
    def set_pull(self, k: int, mm: float) -> None:
        """Motor ``k``'s pull (mm from the tendon's true zero; negative: slack)."""
        with self.lock:
            self.pull_mm[k] = float(mm)

    def set_force_cap(self, cap: float) -> None:
        """The servos' current limit as a tension cap; the tendon pulls at most min(arm, cap)."""
        with self.lock:
            self.force_limit = float(min(cap, self.model.params.force_limit))

    # physics --------------------------------------------------------------------------------
    def stiffness(self) -> np.ndarray:
        """The joints' stiffness at their temperatures (3N,)."""
        from origami_ros.sim.thermal import stiffness_from_temperature  # noqa: PLC0415

        p = self.model.params
        with self.temp_lock:
            T = self.temperature.copy()
        s = stiffness_from_temperature(T, self.thermal) * self._scale
        return np.clip(s, p.s_min, p.s_max)

    def model_command(self) -> np.ndarray:
        """The model's D (mm) for the present pulls."""
        d_max = float(self.model.params.d_max)
        return np.clip(np.maximum(self.pull_mm, 0.0) + np.asarray(self.arm.tendon_offset_mm),
                       0.0, d_max) * (self.pull_mm > 0)

    def _model(self):
        fl = round(self.force_limit, 12)
        if fl not in self._models:
            from origami_ros.model import ForwardModel  # noqa: PLC0415

            self._models[fl] = ForwardModel(
                n_modules=self.n, params=dataclasses.replace(self.model.params, force_limit=fl))
        return self._models[fl]

    def equilibrium(self) -> Any:
        """The arm's equilibrium now (solved again when the pull or the stiffness changed)."""
        with self.lock:
            D, S = self.model_command(), self.stiffness()
            key = self._solved_for
            # the stiffness drifts on every heater tick while the joints settle: a change
            # below 1e-4 (0.01 % of the range; far below what a tracker resolves) reuses the
            # last equilibrium instead of solving 100 times a second
            if key is None or np.max(np.abs(key[0] - D)) > 1e-9 or \
                    np.max(np.abs(key[1] - S)) > 1e-4 or key[2] != self.force_limit:
                start = self._eq if key is not None and key[2] == self.force_limit else None
                eq = self._model().solve(D, S, start=start)
                if not bool(eq.converged):
                    eq = self._model().solve(D, S)
                self._eq = eq
                self._solved_for = (D.copy(), S.copy(), self.force_limit)
                self.solves += 1
            return self._eq

    def achieved_pull_mm(self) -> np.ndarray:
        """Where each motor's tendon really is (mm from the true zero), (3,).

        Slack: the pull itself; taut: the model's achieved displacement minus the offset.
        """
        with self.lock:
            eq = self.equilibrium()
            out = self.pull_mm.copy()
            taut = self.pull_mm > 0
            ach = np.asarray(eq.tendon_displacement) - np.asarray(self.arm.tendon_offset_mm)
            out[taut] = np.minimum(self.pull_mm[taut], np.maximum(ach[taut], 0.0))
            return out

    def tension(self) -> np.ndarray:
        """Tendon tensions (3,), model units; 0 where slack."""
        with self.lock:
            eq = self.equilibrium()
            return np.where(self.pull_mm > 0, np.maximum(np.asarray(eq.tendon_tension), 0.0),
                            0.0)

    def tip(self) -> tuple[np.ndarray, np.ndarray]:
        """The tip's true position (3,) mm and rotation (3, 3)."""
        with self.lock:
            eq = self.equilibrium()
            return np.asarray(eq.tip_position, float).copy(), np.asarray(eq.tip_rotation,
                                                                         float).copy()

    def measured_tip(self) -> tuple[np.ndarray, np.ndarray]:
        """The tip as a tracker sees it (the arm file's ``tip_noise_mm`` added), mm."""
        p, R = self.tip()
        s = self.arm.sensors.tip_noise_mm
        return (p + self.rng.normal(0.0, s, 3) if s > 0 else p), R
