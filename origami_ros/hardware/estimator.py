"""What the hardware cannot measure, estimated from the model. No rclpy.

The arm measures tendon displacements (encoders), tensions (motor currents), joint temperatures
(thermistors) and, when the tracker sees it, the tip. The policy and the command guard were
trained on fold angles, plate poses and stiffness too: :class:`StateEstimator` gives them from
the arm file's model (:meth:`origami_ros.calibration.arm_file.ArmFile.forward_model`) solved at
the **measured** displacements with the stiffness of the **measured** temperatures
(:meth:`~origami_ros.calibration.arm_file.ArmFile.stiffness`), warm-started from the last
estimate, so the observation is the one the policy was trained on. A solve that fails keeps the
last good estimate (``ok`` false in the result). Units: mm, degC, model units.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from origami_ros.calibration.arm_file import ArmFile
from origami_ros.sim.thermal import stiffness_from_temperature

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from origami_ros.model.forward import Equilibrium

__all__ = ['StateEstimator', 'Estimate']


@dataclass(frozen=True)
class Estimate:
    """One estimate: ``stiffness`` (3N,), ``eq`` (the model's equilibrium), ``ok``, ``error``."""

    stiffness: np.ndarray
    eq: Equilibrium
    ok: bool
    error: str = ''


class StateEstimator:
    """See the module docstring.

    Args:
        arm: the arm file the host believes in (its model, curve, scales, offsets).
    """

    def __init__(self, arm: ArmFile):
        self.arm = arm
        self.model = arm.forward_model()
        self.n = arm.n_modules
        self._thermal = arm.thermal_params()
        self._scale = np.asarray(arm.stiffness_scale, float)
        self._offset = np.asarray(arm.tendon_offset_mm, float)
        p = self.model.params
        self.d_max = float(p.d_max)
        self.eq = self.model.solve(np.zeros(3), self.stiffness(np.full(3 * self.n,
                                                                       self._thermal.ambient)))

    def stiffness(self, temperature_c: ArrayLike) -> np.ndarray:
        """The arm's joint stiffness at measured temperatures (3N,), in the model's range."""
        T = np.asarray(temperature_c, float).reshape(3 * self.n)
        p = self.model.params
        s = stiffness_from_temperature(np.nan_to_num(T, nan=self._thermal.ambient),
                                       self._thermal) * self._scale
        return np.clip(s, p.s_min, p.s_max)

    def model_displacement(self, measured_mm: ArrayLike) -> np.ndarray:
        """The model's D of measured tendon pulls: ``pull + tendon_offset_mm`` while taut.

        (A pull <= 0 is a slack tendon: D = 0, as the emulated arm; clipped to [0, d_max].)
        """
        m = np.asarray(measured_mm, float).reshape(3)
        return np.where(m > 0.0, np.clip(m + self._offset, 0.0, self.d_max), 0.0)

    def update(self, measured_mm: ArrayLike, temperature_c: ArrayLike) -> Estimate:
        """Solve the model at the measured displacements and temperatures."""
        S = self.stiffness(temperature_c)
        D = self.model_displacement(measured_mm)
        try:
            eq = self.model.solve(D, S, start=self.eq)
        except (ValueError, FloatingPointError, ArithmeticError) as e:
            return Estimate(S, self.eq, False, f'model refused the measured state ({e})')
        fields = (eq.tip_position, eq.plate_poses, eq.vsj_angles)
        if not (bool(eq.converged) and all(np.isfinite(np.asarray(f)).all() for f in fields)):
            eq2 = self.model.solve(D, S)
            if not bool(eq2.converged):
                return Estimate(S, self.eq, False, f'model did not converge at D = '
                                                   f'{np.round(D, 2).tolist()} mm')
            eq = eq2
        self.eq = eq
        return Estimate(S, eq, True)
