"""How a controller uses an arm file as its model, and what a true arm then does. No rclpy.

A controller (planner, command guard, policy) works in the model's coordinates: a *design*
stiffness per joint and the displacements the motors pull. With an arm file as its model it

* plans and guards on :func:`controller_model` (the arm file's ``kappa`` and ``force_limit``),
* asks the heaters for the temperatures that give the design on *its* arm,
  ``T_k = curve^-1(S_k / stiffness_scale_k)`` (:func:`heater_temperatures`; a design outside what
  a joint can reach is clamped to its plateau),
* sends ``D - tendon_offset_mm`` so that the motors pull ``D`` on its arm.

A true arm (another arm file) then has the stiffness ``curve_true(T_k) * scale_true_k`` and pulls
``D + offset_true - offset_controller``. :func:`true_arm_arrays` gives those per-arm arrays for
:meth:`origami_ros.envs.core.ReachCore.use_true_arms` (the batched offline dynamics), so one run
can have a true arm and a controller's arm that differ (``--arm-config`` /
``--controller-arm-config``). With the controller's arm equal to the true arm the true arm has
exactly the design (within the joints' range) and the nominal offsets: the exact-model case.

Over ROS the same rules are :class:`ControllerArm`, the arm file of a node that takes
``arm_config`` (``policy_node``, ``stiffness_scheduler``): the arm backends (``sim_node``,
``hardware_node``) take and report tendon commands and displacements in the motors' frame (the
motor pulls ``command + offset`` of the arm), and the controller converts at that crossing.
"""
from __future__ import annotations

import os
from collections import deque
from typing import TYPE_CHECKING

import numpy as np

from origami_ros.sim.thermal import stiffness_from_temperature, temperature_for_stiffness

from .arm_file import ArmFile, load_arm

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from origami_ros.model import ForwardModel

__all__ = ['controller_model', 'design_range', 'heater_temperatures', 'true_stiffness',
           'true_arm_arrays', 'ControllerArm']


def design_range(arm: ArmFile) -> tuple[np.ndarray, np.ndarray]:
    """Per joint, the designs the arm's heaters can give (3N lows, 3N highs).

    ``[s_soft, s_rigid] * stiffness_scale_k`` (the curve's plateaus, within the safe setpoint
    range) within the model's design range ``[s_min, s_max]``.
    """
    p, th = arm.nominal_model_params(), arm.thermal_params()
    scale = np.asarray(arm.stiffness_scale)
    lo = np.clip(stiffness_from_temperature(th.setpoint_max, th) * scale, p.s_min, p.s_max)
    hi = np.clip(stiffness_from_temperature(th.setpoint_min, th) * scale, p.s_min, p.s_max)
    return lo, np.maximum(hi, lo)


def controller_model(arm: ArmFile) -> ForwardModel:
    """The forward model a controller plans and guards on.

    The arm file's physics parameters with the nominal design range, and as its
    ``design_range`` what each of the arm's joints can reach (:func:`design_range`): the planner
    searches designs there (:func:`origami_ros.design.search.design_bounds`), so that the
    heaters can give the design it plans (a weaker joint cannot be made as rigid as a nominal
    one). For the nominal file that is the nominal range.
    """
    from origami_ros.model import ForwardModel  # noqa: PLC0415

    fm = ForwardModel(n_modules=arm.n_modules, params=arm.nominal_model_params())
    fm.design_range = design_range(arm)
    return fm


def heater_temperatures(arm: ArmFile, design: np.ndarray) -> np.ndarray:
    """Temperatures (°C) that give ``design`` (3N or (B, 3N)) on ``arm``, clamped per joint."""
    th = arm.thermal_params()
    S = np.asarray(design, dtype=float) / np.asarray(arm.stiffness_scale)
    return temperature_for_stiffness(np.clip(S, th.s_soft, th.s_rigid), th)


def true_stiffness(true: ArmFile, controller: ArmFile, design: np.ndarray) -> np.ndarray:
    """The true arm's stiffness when the controller heats for ``design`` on its arm."""
    T = heater_temperatures(controller, design)
    return stiffness_from_temperature(T, true.thermal_params()) * np.asarray(
        true.stiffness_scale)


def true_arm_arrays(true: ArmFile, controller: ArmFile, designs: np.ndarray) -> dict:
    """Per-arm physics of ``true`` run by a controller of ``controller`` for B designs.

    Returns:
        ``stiffness`` (B, 3N), ``force_limit`` (B,), ``kappa`` (B,), ``tendon_offset`` (B, 3)
        (what the motors pull beyond the controller's model: ``offset_true -
        offset_controller``), the arguments of ``ReachCore.use_true_arms``.
    """
    if true.n_modules != controller.n_modules:
        raise ValueError(f'true arm {true.name!r} has {true.n_modules} modules, the '
                         f'controller\'s arm {controller.name!r} {controller.n_modules}')
    D = np.atleast_2d(np.asarray(designs, dtype=float))
    B = D.shape[0]
    m = true.nominal_model_params()
    off = np.asarray(true.tendon_offset_mm) - np.asarray(controller.tendon_offset_mm)
    return {'stiffness': true_stiffness(true, controller, D),
            'force_limit': np.full(B, m.force_limit), 'kappa': np.full(B, m.kappa),
            'tendon_offset': np.tile(off, (B, 1))}


class ControllerArm:
    """A controller's arm file at the ROS boundary (no rclpy; the nodes are its glue).

    * :meth:`model`: the forward model to plan and guard on (:func:`controller_model`).
    * :meth:`setpoints`: heater setpoints for a design, on the file's curve and scales
      (:func:`heater_temperatures`, clamped to the file's safe setpoint range), and
      :meth:`reachable` the stiffness the file says those setpoints give (the design where a
      joint can reach it, its plateau where it cannot).
    * :meth:`stiffness`: the stiffness the file gives measured temperatures, the controller's
      belief (``curve(T_k) * stiffness_scale_k``, within the model's design range).
    * :meth:`to_arm_mm` / :meth:`from_arm_mm`: commands cross to the motors' frame as
      ``clip(D - offset, 0, d_max)`` (the motors then pull ``D`` on the file's arm); a command
      the arm reports back is ours (the model's ``D`` we sent for it) when it equals one of the
      last two we sent, else ``clip(c + offset, 0, d_max)``: a command clipped at 0 (a design
      ``D`` below a positive offset) does not look like a jump of the arm's state.
    """

    def __init__(self, arm: ArmFile):
        self.arm = arm
        self.offset_mm = np.asarray(arm.tendon_offset_mm, dtype=float)
        p = arm.nominal_model_params()
        self.d_max_mm = float(p.d_max)
        self.s_range = (float(p.s_min), float(p.s_max))
        self._thermal = arm.thermal_params()
        self._sent: deque = deque(maxlen=2)
        self.to_arm_mm(np.zeros(3))     # the arm at rest is at our D = 0 (released)

    @classmethod
    def load(cls, path: str | os.PathLike, n_modules: int) -> ControllerArm:
        """The arm file at ``path`` for an ``n_modules`` arm.

        Raises:
            FileNotFoundError, ValueError: no such file, not an arm file, another arm size.
        """
        arm = load_arm(path)
        if arm.n_modules != n_modules:
            raise ValueError(f'arm file {path} ({arm.name!r}) has {arm.n_modules} modules, '
                             f'the node {n_modules}')
        return cls(arm)

    def model(self) -> ForwardModel:
        """The forward model the controller plans and guards on."""
        return controller_model(self.arm)

    def setpoints(self, design: ArrayLike) -> np.ndarray:
        """Heater setpoints (°C, 3N) for a design (3N) on this arm, in its safe range."""
        th = self._thermal
        return np.clip(heater_temperatures(self.arm, design), th.setpoint_min,
                       th.setpoint_max)

    def stiffness(self, temperature_c: ArrayLike) -> np.ndarray:
        """The stiffness the file gives these temperatures (3N), in the design range."""
        S = stiffness_from_temperature(np.asarray(temperature_c, dtype=float),
                                       self._thermal) * np.asarray(self.arm.stiffness_scale)
        return np.clip(S, *self.s_range)

    def reachable(self, design: ArrayLike) -> np.ndarray:
        """The stiffness the file says :meth:`setpoints` of ``design`` give (3N)."""
        return self.stiffness(self.setpoints(design))

    def to_arm_mm(self, d_mm: ArrayLike) -> np.ndarray:
        """The motors' command (mm) for the model's displacements ``d_mm`` (3,)."""
        D = np.clip(np.asarray(d_mm, dtype=float).reshape(3), 0.0, self.d_max_mm)
        c = np.clip(D - self.offset_mm, 0.0, self.d_max_mm)
        self._sent.append((D.copy(), c.copy()))
        return c

    def from_arm_mm(self, c_mm: ArrayLike) -> np.ndarray:
        """The model's displacements (mm) of a command the arm reports (3,)."""
        c = np.asarray(c_mm, dtype=float).reshape(3)
        for D, sent in reversed(self._sent):
            if np.allclose(c, sent, rtol=0.0, atol=1e-6):
                return D.copy()
        return np.clip(c + self.offset_mm, 0.0, self.d_max_mm)
