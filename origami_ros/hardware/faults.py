"""The fault table of ``docs/spec/hardware.md`` and the safe-state sequence. No rclpy.

:data:`FAULTS` names every fault the hardware backend detects, the spec row it covers, whether it
is a communication fault (safe state within 100 ms of detection), and how the device emulators
inject it (``origami-bringup --backend emulated --fault NAME``; ``--fault help`` prints this
table). :class:`SafetySupervisor` latches the first fault, runs the safe state's steps and says
when it is reached:

1. heaters off: commanded off and reported off by the board, or (the board silent) its watchdog
   lapsed since the last reply;
2. tendons held: torque on with goal = present position, or where torque is lost, reported as
   lost (a servo that shut down, rebooted, or a bus that is gone: the servos' own bus watchdog
   stops them ``bus_watchdog_ms`` after the last packet);
3. the episode ended (the node publishes ``arm_fault``; the policy node ends its episode with the
   reason on ``/goal_status`` and ``/episode_done``), an ERROR on ``/diagnostics`` naming the
   fault, everything recorded.

Nothing moves again until :meth:`SafetySupervisor.clear` (the node's ``~/clear_fault`` service,
a person's decision), which the node only calls once the devices answer again; the arm then
starts from its measured state.
"""
from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ['FaultSpec', 'FAULTS', 'FAULT_NAMES', 'SafetySupervisor', 'FaultEvent',
           'fault_help']


@dataclass(frozen=True)
class FaultSpec:
    """One fault: ``name``, the spec ``row`` it covers, ``comm``, the emulator's injection."""

    name: str
    row: str
    detected_by: str
    comm: bool
    device: str          # servo | servo_port | heater | tracker
    action: str          # the emulator's fault
    target: int = 0      # servo ID / heater channel
    safe_state: bool = True   # False: a WARN only (the tracker when not required)


FAULTS: tuple[FaultSpec, ...] = (
    FaultSpec('servo_silent', 'servo status packets stop or arrive corrupt',
              'read timeout, within 3 control periods', True, 'servo', 'silent'),
    FaultSpec('servo_corrupt', 'servo status packets stop or arrive corrupt',
              'checksum, within 3 control periods', True, 'servo', 'corrupt'),
    FaultSpec('servo_hw_error', 'servo hardware-error bit (overload, overheating, voltage)',
              "the status's error field", False, 'servo', 'hw_error', 2),
    FaultSpec('servo_reboot', 'servo rebooted (torque off, position lost)',
              'torque-enable and position read back', False, 'servo', 'reboot', 3),
    FaultSpec('bus_unplugged', 'serial bus unplugged', 'port error', True, 'servo_port',
              'unplug'),
    FaultSpec('heater_no_rise', 'heater does not warm (wire broken)',
              'no 2 degC rise within a watch period while heating', False, 'heater',
              'wire_broken', 4),
    FaultSpec('heater_runaway', 'heater runs away',
              'temperature above the setpoint by a margin, or above the hard maximum', False,
              'heater', 'runaway', 4),
    FaultSpec('thermistor_open', 'thermistor open or shorted',
              'reading outside the physical range', False, 'heater', 'thermistor_open', 7),
    FaultSpec('thermistor_short', 'thermistor open or shorted',
              'reading outside the physical range', False, 'heater', 'thermistor_short', 7),
    FaultSpec('board_silent', 'heater board silent', 'read timeout', True, 'heater', 'silent'),
    FaultSpec('tracker_dropout', 'tracker drops out or goes stale',
              'age of the last pose (WARN: the model estimate takes over)', False, 'tracker',
              'dropout', safe_state=False),
    FaultSpec('tracker_dropout_required', 'tracker drops out or goes stale',
              'age of the last pose (the episode needs the tracker: safe state)', False,
              'tracker', 'dropout'),
)
FAULT_NAMES = tuple(f.name for f in FAULTS)
BY_NAME = {f.name: f for f in FAULTS}


def fault_help() -> str:
    """One name per line, each followed by the spec row it covers (``--fault help``)."""
    return '\n'.join(f'{f.name}\n    {f.row} | detected by {f.detected_by}' for f in FAULTS)


@dataclass
class FaultEvent:
    """A detected fault."""

    name: str
    detail: str
    component: str
    t: float              # time.monotonic() of detection
    wall: float           # time.time() of detection (compared across processes)

    @property
    def comm(self) -> bool:
        """Whether it is a communication fault (safe state within 100 ms)."""
        spec = BY_NAME.get(self.name)
        return bool(spec and spec.comm)


@dataclass
class SafetySupervisor:
    """The latched fault and the safe-state sequence (see the module docstring)."""

    active: FaultEvent | None = None
    others: list[FaultEvent] = field(default_factory=list)
    heaters: str = ''          # how the heaters are off ('' until they are)
    tendons: str = ''          # how the tendons are held or why not ('' until known)
    heaters_t: float | None = None
    tendons_t: float | None = None
    safe_t: float | None = None
    safe_wall: float | None = None
    history: list[dict] = field(default_factory=list)

    @property
    def faulted(self) -> bool:
        """A fault is latched."""
        return self.active is not None

    @property
    def safe(self) -> bool:
        """The safe state has been reached."""
        return self.safe_t is not None

    def report(self, name: str, detail: str, component: str, t: float, wall: float) -> bool:
        """A fault was detected; True when it is the first (the safe state starts now)."""
        ev = FaultEvent(name, detail, component, t, wall)
        if self.active is None:
            self.active = ev
            self.history.append({'fault': name, 'detail': detail, 'component': component,
                                 'detected_wall': wall})
            return True
        if all(o.name != name or o.component != component for o in [self.active, *self.others]):
            self.others.append(ev)
        return False

    def heaters_off(self, how: str, t: float, wall: float) -> None:
        """The heaters are off (how), at ``t``."""
        if not self.heaters:
            self.heaters, self.heaters_t = how, t
            self._check(t, wall)

    def tendons_safe(self, how: str, t: float, wall: float) -> None:
        """The tendons are held or reported lost (how), at ``t``."""
        if not self.tendons:
            self.tendons, self.tendons_t = how, t
            self._check(t, wall)

    def _check(self, t: float, wall: float) -> None:
        if self.active is not None and self.heaters and self.tendons and self.safe_t is None:
            self.safe_t, self.safe_wall = t, wall
            self.history[-1].update(safe_wall=wall, heaters=self.heaters, tendons=self.tendons,
                                    safe_state_s=round(t - self.active.t, 4))

    def summary(self) -> str:
        """One line: the fault, how the safe state was reached, what else was seen."""
        if self.active is None:
            return 'no fault'
        a = self.active
        s = f'FAULT {a.name} ({a.component}): {a.detail}'
        if self.safe:
            s += (f'; safe state after {self.safe_t - a.t:.3f} s: heaters {self.heaters}; '
                  f'tendons {self.tendons}')
        else:
            s += '; reaching the safe state'
        if self.others:
            s += '; also ' + ', '.join(o.name for o in self.others)
        s += '; nothing moves until ~/clear_fault'
        return s

    def clear(self) -> FaultEvent | None:
        """Forget the fault (the devices answer again); the fault that was cleared."""
        a = self.active
        self.active, self.others = None, []
        self.heaters = self.tendons = ''
        self.heaters_t = self.tendons_t = self.safe_t = self.safe_wall = None
        return a
