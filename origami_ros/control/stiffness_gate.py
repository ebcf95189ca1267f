"""The stiffness scheduler's rules: :class:`StiffnessGate` (no rclpy).

``stiffness_scheduler`` is thin glue around it: the node feeds it the latest tendon state and
stiffness with their receive times and publishes what its ``tick`` decides.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from origami_ros.sim.thermal import temperature_for_stiffness

__all__ = ['GateStatus', 'StiffnessGate']


class GateStatus:
    """What :meth:`StiffnessGate.tick` decided.

    Attributes:
        publish_setpoints: publish :attr:`StiffnessGate.setpoints` now.
        ready: the readiness to publish (None: not decided yet, publish nothing).
        waiting: why a new target waits (empty when it does not).
        waiting_kind: ``no_joint_states``, ``unknown`` or ``loaded`` (a stable warning key).
    """

    publish_setpoints: bool = False
    ready: bool | None = None
    waiting: str = ''
    waiting_kind: str = ''


@dataclass
class StiffnessGate:
    """The stiffness scheduler's rules, without ROS (``stiffness_scheduler`` is its glue).

    * A new target is turned into heater setpoints (inverse thermoplastic curve). They are
      applied only while the tendons are released (no tension above ``load_threshold`` and no
      displacement above ``displacement_threshold`` in a fresh ``joint_states``; with an arm
      file whose ``tendon_offset_mm`` pulls a tendon at a zero command, that tendon's tension is
      not counted: a zero command is as released as it gets; a negative offset leaves it slack
      up to that much pull), unless the
      joints already meet the target: then applying it changes nothing and it is applied at
      once, readiness kept (a restarted scheduler re-applying the running design, or a new
      target equal to the current stiffness).
    * Readiness: undecided (nothing published) until the first stiffness reading or
      ``startup_timeout`` after start; true once every VSJ stayed within ``tolerance`` of the
      applied target for ``settle_time``; false while a target waits, while the stiffness is
      outside the tolerance, or when it is stale. An undecided gate whose joints are within
      tolerance stays undecided until settled, so a restart never publishes a false readiness
      for a target the joints meet.

    Args:
        n_vsj: number of VSJs (3N).
        thermal_params: the thermoplastic curve and safe setpoint range.
        tolerance: stiffness tolerance.
        settle_time: s within tolerance before ready.
        load_threshold: tension above which a tendon carries load.
        displacement_threshold: displacement (m) above which a tendon is not released.
        input_timeout: s after which an input is stale.
        startup_timeout: s after ``start`` during which a missing stiffness reading leaves the
            readiness undecided.
        start: the gate's start time, s.
        arm: the controller's arm file (:class:`origami_ros.calibration.control.ControllerArm`)
            or None (the nominal curve). With one, a target's setpoints are on the file's
            curve and scales, and the readiness compares the stiffness fed in (the file's
            belief of the measured temperatures, :meth:`set_temperatures`) with what the
            file says those setpoints give (:meth:`ControllerArm.reachable`).
    """

    n_vsj: int
    thermal_params: Any
    tolerance: float = 0.05
    settle_time: float = 1.0
    load_threshold: float = 1e-3
    displacement_threshold: float = 5e-4
    input_timeout: float = 1.0
    startup_timeout: float = 10.0
    start: float = 0.0
    arm: Any = None
    target: np.ndarray | None = None
    setpoints: np.ndarray | None = None
    applied: bool = False
    pending: bool = False
    ready: bool | None = None

    def __post_init__(self) -> None:
        self._within_since: float | None = None
        self._tendons: tuple[np.ndarray, np.ndarray] | None = None
        self._tendons_t = -math.inf
        self._stiff: np.ndarray | None = None
        self._stiff_t = -math.inf

    # inputs ------------------------------------------------------------------------------
    def set_tendons(self, displacement_m: np.ndarray, tension: np.ndarray, t: float) -> None:
        """Tendon displacements (3,) m and tensions (3,) of a ``joint_states`` at ``t`` s."""
        self._tendons = (np.asarray(displacement_m, float), np.asarray(tension, float))
        self._tendons_t = t

    def set_stiffness(self, s: np.ndarray, t: float) -> None:
        """Measured stiffness (3N,) at ``t`` s."""
        self._stiff, self._stiff_t = np.asarray(s, float).reshape(self.n_vsj), t

    def set_temperatures(self, temperature_c: np.ndarray, t: float) -> None:
        """Measured temperatures (3N,) at ``t`` s: the arm file's stiffness of them."""
        self.set_stiffness(self.arm.stiffness(np.asarray(temperature_c, float)), t)

    def _goal(self, target: np.ndarray) -> np.ndarray:
        """What the joints should read for ``target`` (the file's reachable stiffness)."""
        return target if self.arm is None else self.arm.reachable(target)

    def meets(self, target: np.ndarray, now: float) -> bool:
        """Whether a fresh stiffness reading is within tolerance of ``target``."""
        return self._stiff is not None and now - self._stiff_t <= self.input_timeout and \
            bool(np.all(np.abs(self._stiff - self._goal(target)) <= self.tolerance))

    def set_target(self, target: np.ndarray, now: float) -> bool:
        """A new target (3N,); returns False when it equals the current one (within 1e-9).

        Raises:
            ValueError: a stiffness outside the thermoplastic's range.
        """
        target = np.asarray(target, float).reshape(self.n_vsj)
        if self.target is not None and np.allclose(target, self.target, rtol=0, atol=1e-9):
            return False
        pr = self.thermal_params
        self.setpoints = self.arm.setpoints(target) if self.arm is not None else np.clip(
            temperature_for_stiffness(target, pr), pr.setpoint_min, pr.setpoint_max)
        self.target = target.copy()
        self.applied = False
        self.pending = True
        if not self.meets(self.target, now):
            self._within_since = None
            if self.ready is not None:          # decided: a target not met drops readiness
                self.ready = False
        return True

    def tendon_load(self, now: float) -> tuple[bool | None, str]:
        """``(loaded, description)``; ``loaded`` is None when unknown (no or stale data)."""
        if self._tendons is None:
            return None, 'no joint_states received yet'
        age = now - self._tendons_t
        if age > self.input_timeout:
            return None, f'joint_states is stale ({age:.1f} s old)'
        disp, ten = self._tendons
        lt, dt = self.load_threshold, self.displacement_threshold
        # an arm file whose offset pulls a tendon at a zero command: that tendon cannot be
        # released further (its tension is the arm's at rest), its displacement says it all
        # (and a negative offset leaves a tendon slack up to |offset| of the motors' pull)
        off = np.zeros(3) if self.arm is None else self.arm.offset_mm
        pulled, slack = off > 0.0, np.maximum(-off, 0.0) * 1e-3
        loaded = [k + 1 for k in range(3)
                  if (ten[k] > lt and not pulled[k]) or disp[k] > dt + slack[k]]
        desc = (f'tendon tension {np.round(ten, 4).tolist()} (threshold {lt:g}), '
                f'displacement {np.round(disp * 1e3, 2).tolist()} mm (threshold '
                f'{dt * 1e3:g} mm)')
        return (True, f'tendon(s) {loaded} loaded: {desc}') if loaded else (False, desc)

    # the decision ------------------------------------------------------------------------
    def tick(self, now: float) -> GateStatus:
        """Apply a waiting target when allowed and update the readiness.

        Args:
            now: time on the inputs' clock, s.

        Returns:
            What to publish (see :class:`GateStatus`).
        """
        out = GateStatus()
        if self.pending:
            met = self.meets(self.target, now)
            loaded, desc = self.tendon_load(now)
            if met or loaded is False:
                self.pending, self.applied = False, True
                out.publish_setpoints = True
                if not met:
                    self._within_since = None
            else:
                out.waiting = (f'waiting to change stiffness: stiffness may only change while '
                               f'the tendons are released; {desc}')
                out.waiting_kind = 'no_joint_states' if self._tendons is None else \
                    ('unknown' if loaded is None else 'loaded')
        self.ready = self._readiness(now)
        out.ready = self.ready
        return out

    def _readiness(self, now: float) -> bool | None:
        undecided = self.ready is None
        early = undecided and self._stiff is None and now - self.start < self.startup_timeout
        if self.target is None:
            return None if early else False
        if self._stiff is None or now - self._stiff_t > self.input_timeout:
            self._within_since = None
            return None if early else False
        if self.pending:
            return None if undecided and self.meets(self.target, now) else False
        if np.all(np.abs(self._stiff - self._goal(self.target)) <= self.tolerance):
            if self._within_since is None:
                self._within_since = now
            if now - self._within_since >= self.settle_time:
                return True
            return None if undecided else self.ready
        self._within_since = None
        return False
