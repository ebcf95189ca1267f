"""The ``--arm-config TRUE --controller-arm-config MODEL`` pair of the offline tools.

``--arm-config`` alone: the arm that runs and the controller's model are that file (a calibrated
arm used as calibrated); both empty: the nominal arm everywhere (the tools behave as before).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .arm_file import ArmFile, load_arm
from .control import controller_model, true_arm_arrays

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from origami_ros.model import ForwardModel

__all__ = ['ArmPair', 'resolve_arms']


@dataclass
class ArmPair:
    """The true arm, the controller's arm and the controller's forward model."""

    true: ArmFile
    controller: ArmFile
    model: ForwardModel

    def arrays(self, designs: ArrayLike) -> dict:
        """``ReachCore.use_true_arms`` arrays for these designs (B, 3N)."""
        return true_arm_arrays(self.true, self.controller, np.asarray(designs, dtype=float))


def resolve_arms(arm_config: str, controller_arm_config: str = '') -> ArmPair | None:
    """The pair, or None when neither file is given (nominal, no change of behaviour).

    Raises:
        FileNotFoundError, ValueError: a file that is missing or not the schema.
    """
    if not arm_config and not controller_arm_config:
        return None
    true = load_arm(arm_config or None)
    ctrl = load_arm(controller_arm_config) if controller_arm_config else true
    if true.n_modules != ctrl.n_modules:
        raise ValueError(f'--arm-config {true.name!r} has {true.n_modules} modules, '
                         f'--controller-arm-config {ctrl.name!r} {ctrl.n_modules}')
    return ArmPair(true, ctrl, controller_model(ctrl))
