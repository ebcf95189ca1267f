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
"""
from __future__ import annotations

import numpy as np

from origami_ros.sim.thermal import stiffness_from_temperature, temperature_for_stiffness

from .arm_file import ArmFile

__all__ = ['controller_model', 'heater_temperatures', 'true_stiffness', 'true_arm_arrays']


def controller_model(arm: ArmFile):
    """The forward model a controller plans and guards on.

    The arm file's physics parameters with the nominal design range (designs are asked of the
    scheduler within it).
    """
    from origami_ros.model import ForwardModel  # noqa: PLC0415

    return ForwardModel(n_modules=arm.n_modules, params=arm.nominal_model_params())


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
