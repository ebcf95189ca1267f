"""Homing the tendons: slack first, then the threshold where the tendon starts to pull. No rclpy.

The encoder position that means "tendon at zero" is not known at power-up (the spool may have
been wound by hand, a servo replaced). :class:`Homing` finds it for the three tendons, one
after the other, in displacement units of the configured zero (mm):

1. ``slack``: every tendon is unwound by ``slack_mm`` from where it is, so that none pulls;
2. ``seek`` (tendon by tendon): wind in by ``step_mm`` per period until the measured tension
   passes ``threshold_tension`` (the tendon has come taut and the tip starts to move); the zero
   is the last position where the tension was still below a tenth of the threshold (slack:
   a released tendon reads no tension there), and the tendon goes back there;
3. ``done``, or ``failed`` when ``max_travel_mm`` was wound without reaching the threshold.

:meth:`Homing.step` takes the measured displacements and tensions and returns the goals to
command (mm), so a node runs it one control period at a time and a test runs it on the
emulator.
"""
from __future__ import annotations

import numpy as np

from origami_ros.hardware.config import HomingConfig

__all__ = ['Homing']


class Homing:
    """See the module docstring."""

    def __init__(self, cfg: HomingConfig):
        self.cfg = cfg
        self.phase = 'idle'
        self.k = 0
        self.goal = np.zeros(3)
        self.zero_mm = np.full(3, np.nan)
        self.start_mm = np.zeros(3)
        self.below = np.zeros(3)
        self.error = ''

    @property
    def done(self) -> bool:
        """Homing finished: the zeros are known."""
        return self.phase == 'done'

    @property
    def failed(self) -> bool:
        """Homing gave up (``error`` says why)."""
        return self.phase == 'failed'

    def start(self, measured_mm: np.ndarray) -> np.ndarray:
        """Begin at the measured displacements; the first goals (the slack)."""
        m = np.asarray(measured_mm, float).reshape(3)
        self.goal = m - self.cfg.slack_mm
        self.phase, self.k, self.error = 'slack', 0, ''
        self.zero_mm[:] = np.nan
        return self.goal.copy()

    def step(self, measured_mm: np.ndarray, tension: np.ndarray) -> np.ndarray:
        """One period: the goals to command now (mm)."""
        m = np.asarray(measured_mm, float).reshape(3)
        ten = np.asarray(tension, float).reshape(3)
        c = self.cfg
        if self.phase == 'slack':
            if np.all(np.abs(m - self.goal) < max(0.05, 0.5 * c.step_mm)) and \
                    np.all(ten < 0.5 * c.threshold_tension):
                self.phase, self.k = 'seek', 0
                self.start_mm = m.copy()
                self.below = m.copy()
        elif self.phase == 'seek':
            k = self.k
            if ten[k] >= c.threshold_tension:
                self.zero_mm[k] = self.below[k]
                self.goal[k] = self.below[k]
                self.k += 1
                if self.k == 3:
                    self.phase = 'settle'
            elif m[k] - self.start_mm[k] > c.max_travel_mm:
                self.phase = 'failed'
                self.error = (f'tendon {k + 1}: no tension above {c.threshold_tension:g} within '
                              f'{c.max_travel_mm:g} mm of winding (tendon off its spool, or '
                              f'the threshold too high?)')
            else:
                if abs(m[k] - self.goal[k]) < max(0.05, 0.5 * c.step_mm):
                    if ten[k] < 0.1 * c.threshold_tension:     # still slack: a zero candidate
                        self.below[k] = m[k]
                    self.goal[k] = m[k] + c.step_mm
        elif self.phase == 'settle':
            if np.all(np.abs(m - self.goal) < max(0.05, 0.5 * c.step_mm)):
                self.phase = 'done'
        return self.goal.copy()
