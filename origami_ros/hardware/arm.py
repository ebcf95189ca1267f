"""The real arm as one object: drivers, checks, homing, estimation, faults. No rclpy.

:class:`HardwareArm` is to the hardware backend what :class:`origami_ros.sim.simulator.Simulator`
is to ``sim_node``: everything but the ROS glue. One :meth:`~HardwareArm.step` per control
period:

1. one group sync read of the servos (:class:`~origami_ros.hardware.servo_bus.ServoBus`):
   failed reads count towards ``comm_fail_periods`` (``servo_silent`` / ``servo_corrupt``), a
   port error is ``bus_unplugged``; a complete read is checked for the hardware-error alert
   (``servo_hw_error``), torque that went off without being asked and a position that jumped
   (``servo_reboot``);
2. homing, until done (:class:`~origami_ros.hardware.homing.Homing`): no command is accepted
   before;
3. one SET to the heater board (enable + setpoints; off in a fault), its STATE checked by
   :class:`~origami_ros.hardware.heater_board.HeaterMonitor`; no valid reply for
   ``comm_fail_s`` is ``board_silent``;
4. the estimate (:class:`~origami_ros.hardware.estimator.StateEstimator`) at the measured
   displacements and temperatures, the tip from the tracker while fresh
   (:class:`~origami_ros.hardware.tracker.TipTracker`), else the model's (``tracker_dropout``:
   a WARN, or with ``tracker.required`` a fault);
5. the safe state's progress (:class:`~origami_ros.hardware.faults.SafetySupervisor`).

Commands (:meth:`command`, mm, the model's D) are written at once (one group sync write) when
homed and no fault is latched; the arm file's ``tendon_offset_mm`` is added to what the motors
pull. What the state reports as the tendon's position is the measured pull minus that offset,
and as its command the servo's goal register read back, so ``policy_node``'s
re-synchronisation rule checks its commands against what the motors really hold.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from origami_ros.calibration.arm_file import ArmFile
from origami_ros.hardware import dxl_table as T
from origami_ros.hardware.arm_recovery import clear_fault
from origami_ros.hardware.arm_status import arm_statuses
from origami_ros.hardware.config import HardwareConfig
from origami_ros.hardware.diagnostics import Status
from origami_ros.hardware.estimator import StateEstimator
from origami_ros.hardware.faults import SafetySupervisor
from origami_ros.hardware.heater_board import HeaterBoard, HeaterCommError, HeaterMonitor
from origami_ros.hardware.homing import Homing
from origami_ros.hardware.servo_bus import CommWatch, ServoBus, ServoError, tendon_state
from origami_ros.hardware.tracker import TipTracker
from origami_ros.sim.simulator import quaternion_xyzw

__all__ = ['HardwareArm', 'ArmState', 'StartError']


class StartError(RuntimeError):
    """The arm cannot start (no port, no arm file, a device refused): the message says why."""


@dataclass
class ArmState:
    """What one period measured and estimated (mm, degC, model units)."""

    t: float
    displacement_mm: np.ndarray          # measured pull - offset (3,)
    command_mm: np.ndarray               # the servos' goal registers, read back (3,)
    tension: np.ndarray                  # from the motor currents (3,)
    temperature_c: np.ndarray            # the thermistors (3N,)
    setpoint_c: np.ndarray               # what the board regulates to (3N,)
    duty: np.ndarray                     # heater duty (3N,)
    stiffness: np.ndarray                # the model's at the temperatures (3N,)
    eq: object                           # the model's equilibrium at the measurements
    tip_mm: np.ndarray
    tip_quat: np.ndarray
    tip_source: str                      # tracker | model
    homed: bool
    valid: bool                          # a complete servo read this period
    servo: dict = field(default_factory=dict)


class HardwareArm:
    """See the module docstring.

    Args:
        hw: the hardware configuration, ports set.
        arm: the arm file (its model, curve, force limit).
        home: home on start (else the configured zeros are trusted).

    Raises:
        StartError: a port is missing.
    """

    def __init__(self, hw: HardwareConfig, arm: ArmFile, home: bool = True):
        missing = [name for name, port in (('servo bus (--port)', hw.servo_bus.port),
                                           ('heater board (--heater-port)',
                                            hw.heater_board.port)) if not port]
        if missing:
            raise StartError(f'hardware backend: no port for the {" and the ".join(missing)}; '
                             f'nothing is opened by default')
        self.hw, self.arm = hw, arm
        self.n = arm.n_modules
        self.force_limit = float(arm.nominal_model_params().force_limit)
        self.offset = np.asarray(arm.tendon_offset_mm, float)
        self.bus = ServoBus(hw.servo_bus, self.force_limit)
        self.board = HeaterBoard(hw.heater_board, 3 * self.n)
        self.monitor = HeaterMonitor(hw.heater_board, 3 * self.n)
        self.tracker = TipTracker(hw.tracker)
        self.estimator = StateEstimator(arm)
        self.supervisor = SafetySupervisor()
        self.homing = Homing(hw.homing)
        self.home_on_start = bool(home)
        self.zeros = [float(t.zero) for t in hw.servo_bus.tendons]
        self.servo_watch = CommWatch(hw.servo_bus.comm_fail_periods)
        self.ambient = float(arm.thermal_params().ambient)
        self.setpoints = np.full(3 * self.n, self.ambient)
        self.heating = False                 # no setpoint received yet: heaters off
        self.board_state = None
        self.board_last_ok: float | None = None
        self.board_error = ''
        self.board_first_fail: float | None = None
        self.watchdog_lapses = 0
        self.late_replies = 0          # status packets a read late (ServoBus.was_written)
        self.bus_last_ok: float | None = None
        self.bus_error = ''
        self.port_lost = False
        self.torque_expected = False
        self.pending: np.ndarray | None = None
        self.desired_pull: np.ndarray | None = None     # the last command, written every period
        self._read = None
        self.last_positions: dict[int, int] = {}
        self.state: ArmState | None = None
        self.tracker_warn = ''
        self.tracker_stale_wall: float | None = None   # when a seen tracker went stale
        self.periods = 0
        self.commands_written = 0

    # start-up ---------------------------------------------------------------------------
    def start(self) -> str:
        """Open both devices, check the servo registers, torque on, start homing.

        Returns:
            A one-line summary.

        Raises:
            StartError: what refused.
        """
        try:
            self.bus.open()
            self.bus.configure()
            self.bus.enable_torque()
        except ServoError as e:
            self.bus.close()
            raise StartError(str(e)) from None
        self.torque_expected = True
        try:
            info = self.board.open()
            st = self.board.off()
        except HeaterCommError as e:
            self.bus.close()
            self.board.close()
            raise StartError(str(e)) from None
        self.board_state, self.board_last_ok = st, time.monotonic()
        r = self.bus.read()
        self.bus_last_ok = r.t if r.ok else None
        self.last_positions = {i: s.position for i, s in r.servos.items()}
        if self.home_on_start:
            disp, _, _ = tendon_state(self.hw.servo_bus, r, self.zeros)
            self._write_mm(self.homing.start(disp))
        else:
            self.homing.phase = 'done'
        models = ', '.join(f'ID {i} {T.X_SERIES.get(m, m)}' for i, m in self.bus.models.items())
        return (f'servo bus {self.hw.servo_bus.port} ({models}, {self.hw.servo_bus.mode}, '
                f'current limit {self.bus.current_limit}, bus watchdog '
                f'{self.hw.servo_bus.bus_watchdog_ms} ms); heater board '
                f'{self.hw.heater_board.port} (protocol {info.protocol}, firmware '
                f'0x{info.firmware:04x}, {info.channels} channels, watchdog '
                f'{info.watchdog_ms} ms)')

    def close(self) -> None:
        """Heaters off, tendons held, ports closed (best effort)."""
        try:
            self.board.off()
        except (HeaterCommError, AttributeError, TypeError):
            pass
        self.board.close()
        try:
            self.bus.hold()
        except Exception:
            pass
        self.bus.close()

    @property
    def homed(self) -> bool:
        """Homing has finished (commands are accepted)."""
        return self.homing.done

    # inputs -----------------------------------------------------------------------------
    def _write_mm(self, d_pull_mm: np.ndarray) -> str:
        goals = self.bus.goals_for(d_pull_mm, self.zeros)
        why = self.bus.write_goals(goals)
        if not why:
            self.commands_written += 1
        return why

    def command(self, d_mm: np.ndarray) -> str:
        """Command tendon displacements (mm); '' when written, else why not."""
        if self.supervisor.faulted:
            return f'refused: {self.supervisor.active.name} is latched (~/clear_fault)'
        if not self.homed:
            return f'refused: homing ({self.homing.phase}) has not finished'
        d = np.clip(np.asarray(d_mm, float).reshape(3), 0.0, self.estimator.d_max)
        pull = np.clip(d + self.offset, 0.0, self.estimator.d_max)
        self.desired_pull = pull
        why = self._write_mm(pull)
        return f'not written: {why}' if why else ''

    def set_setpoints(self, T_c: np.ndarray) -> None:
        """Heater setpoints (3N, degC; already in the safe range)."""
        self.setpoints = np.asarray(T_c, float).reshape(3 * self.n).copy()
        self.heating = True

    def heaters_to_ambient(self) -> None:
        """All setpoints at ambient and the heater supply off (the reset)."""
        self.setpoints[:] = self.ambient
        self.heating = False

    def tracker_pose(self, frame_id: str, position_m: np.ndarray, quat_xyzw: np.ndarray,
                     t: float) -> str:
        """A tracker pose received at ``t`` s; '' or why it was refused."""
        return self.tracker.update(frame_id, position_m, quat_xyzw, t)

    # faults -----------------------------------------------------------------------------
    def _fault(self, name: str, detail: str, component: str, t: float) -> None:
        t = time.monotonic()          # detected now (after the read that showed it)
        self.desired_pull = None      # nothing resumes by itself after a fault
        first = self.supervisor.report(name, detail, component, t, time.time())
        if first:
            self._safe_state(t)

    def _safe_state(self, t: float) -> None:
        """The safe state's device actions, at detection (and repeated until confirmed)."""
        sup = self.supervisor
        wall = time.time()
        board_dead = sup.active is not None and sup.active.name == 'board_silent'
        if not sup.heaters and not board_dead:
            try:
                st = self.board.off()
                self.board_state, self.board_last_ok = st, time.monotonic()
                if not st.flag('enabled') and all(d == 0 for d in st.duties):
                    sup.heaters_off('commanded off and reported off (supply open, duty 0)',
                                    time.monotonic(), wall)
            except HeaterCommError as e:
                self.board_error = str(e)
        if not sup.heaters:
            # a silent board is no longer written to (so that its watchdog lapses even if only
            # its replies are lost); a dead one stopped counting at its last reply
            last = self.board_last_ok
            wd = self.hw.heater_board.watchdog_ms / 1e3
            if last is not None and time.monotonic() >= last + wd:
                sup.heaters_off(f'board silent: its watchdog ({wd * 1e3:g} ms) lapsed since '
                                f'the last reply', time.monotonic(), wall)
        if not sup.tendons:
            # this period's read if it was complete (no second read: a failing bus would cost
            # another timeout before the hold goes out)
            r = self._read if not self.port_lost else None
            if r is not None and r.ok:
                lost = [f'ID {i}' for i, s in r.servos.items() if not s.torque]
                why = self.bus.hold()
                if lost:
                    sup.tendons_safe(f'torque lost on {", ".join(lost)} (reported), the others '
                                     f'held at their present position', time.monotonic(), wall)
                elif not why:
                    sup.tendons_safe('held: torque on, goal = present position',
                                     time.monotonic(), wall)
            else:
                wd = self.hw.servo_bus.bus_watchdog_ms / 1e3
                if not self.port_lost and not self.bus.hold():
                    # status lost, but the servos still hear us: they hold where they were
                    sup.tendons_safe('hold sent (goal = last present position); unconfirmed: '
                                     'no valid status packet (if the servos hear nothing '
                                     'either, their bus watchdog stops them)',
                                     time.monotonic(), wall)
                    return
                why = self.bus_error or 'port error'
                sup.tendons_safe(f'reported lost: the bus is gone ({why}), torque state '
                                 f'unknown; the servos stop by their '
                                 f'bus watchdog {wd * 1e3:g} ms after the last packet',
                                 time.monotonic(), wall)

    # the period -------------------------------------------------------------------------
    def _read_servos(self, t: float):
        self._read = None
        if self.port_lost:
            return None
        r = self.bus.read()
        self._read = r
        if r.ok:
            self.servo_watch.update(True, r.t)
            self.bus_last_ok, self.bus_error = r.t, ''
            return r
        self.bus_error = r.detail
        if r.failure == 'port':
            self.port_lost = True
            self._fault('bus_unplugged', f'servo bus {self.hw.servo_bus.port}: {r.detail}',
                        'servo bus', t)
            return None
        if self.servo_watch.update(False, r.t):
            name = 'servo_corrupt' if r.failure == 'corrupt' else 'servo_silent'
            self._fault(name, f'{self.servo_watch.failed} reads in a row failed: {r.detail}',
                        'servo bus', t)
        return None

    def _check_servos(self, r: object, t: float) -> None:
        jump = self.hw.servo_bus.position_jump_mm
        lapsed = [i for i, s in r.servos.items() if s.watchdog == 255]
        if lapsed and not self.supervisor.faulted:
            # this host was silent longer than the bus watchdog: the servos stopped where they
            # were (goal = present); re-arm them there (nothing moves)
            self.watchdog_lapses += 1
            for i in lapsed:
                try:
                    self.bus._write(i, T.BUS_WATCHDOG, 0)
                    self.bus._write(i, T.GOAL_POSITION, r.servos[i].position)
                    self.bus.note_written(i, r.servos[i].position)
                    self.bus._write(i, T.BUS_WATCHDOG, self.hw.servo_bus.watchdog_units)
                except ServoError:
                    pass
        for k, tc in enumerate(self.hw.servo_bus.tendons):
            s = r.servos[tc.id]
            if s.alert:
                names = T.hw_error_names(s.hw_error) or ['alert bit']
                self._fault('servo_hw_error', f'servo ID {tc.id} (tendon {k + 1}): hardware '
                            f'error {", ".join(names)} (Hardware Error Status '
                            f'0x{s.hw_error:02x}); torque {"on" if s.torque else "off"}',
                            f'servo {tc.id}', t)
            elif self.torque_expected and not s.torque:
                self._fault('servo_reboot', f'servo ID {tc.id} (tendon {k + 1}): torque went '
                            f'off without a command (rebooted?)', f'servo {tc.id}', t)
            want = self.bus.written.get(tc.id)
            if s.torque and want is not None and s.goal != want:
                if self.bus.was_written(tc.id, s.goal):
                    self.late_replies += 1    # a late status packet: a write behind, no reboot
                else:
                    self._fault('servo_reboot', f'servo ID {tc.id} (tendon {k + 1}): goal '
                                f'position reads {s.goal}, {want} was written (its registers '
                                f'were reset: rebooted, position lost)', f'servo {tc.id}', t)
            prev = self.last_positions.get(tc.id)
            if prev is not None and abs(s.position - prev) * tc.mm_per_count > jump:
                self._fault('servo_reboot', f'servo ID {tc.id} (tendon {k + 1}): present '
                            f'position jumped {prev} -> {s.position} counts (position lost)',
                            f'servo {tc.id}', t)
            self.last_positions[tc.id] = s.position

    def _heaters(self, t: float) -> None:
        wall = time.time()
        if self.supervisor.faulted:
            if not self.supervisor.heaters:
                self._safe_state(t)
            elif self.supervisor.active.name == 'board_silent':
                pass                        # nothing is sent to a silent board until cleared
            else:
                try:
                    self.board_state = self.board.off()
                    self.board_last_ok = time.monotonic()
                except HeaterCommError as e:
                    self.board_error = str(e)
            return
        try:
            if self.heating:
                st = self.board.set(True, self.setpoints)
            else:
                st = self.board.off()
            self.board_state, self.board_last_ok, self.board_error = st, time.monotonic(), ''
            self.board_first_fail = None
        except HeaterCommError as e:
            self.board_error = str(e)
            now = time.monotonic()
            if self.board_first_fail is None:
                self.board_first_fail = now
            # silence the host did not cause: failed requests for comm_fail_s in a row
            if e.kind == 'port' or now - self.board_first_fail >= \
                    self.hw.heater_board.comm_fail_s:
                last = self.board_last_ok or now
                self._fault('board_silent', f'heater board {self.hw.heater_board.port}: no '
                            f'valid reply for {now - last:.3f} s ({e})', 'heater board', t)
            return
        if st.flag('watchdog_lapsed'):
            self._fault('board_silent', 'heater board: its watchdog lapsed (the host was '
                        'silent too long)', 'heater board', t)
        for f in self.monitor.update(st, t):
            j, face = divmod(f.channel, 3)
            self._fault(f.name, f'heater vsj_{j + 1}_{face + 1}: {f.detail}',
                        f'heater vsj_{j + 1}_{face + 1}', t)
        del wall

    def step(self) -> ArmState | None:
        """One control period (see the module docstring); the state, or None before any read."""
        t = time.monotonic()
        self.periods += 1
        r = self._read_servos(t)
        if r is not None:
            self._check_servos(r, t)
        if r is not None and not self.homed and not self.supervisor.faulted and \
                not self.homing.failed:
            disp, _, ten = tendon_state(self.hw.servo_bus, r, self.zeros)
            goals = self.homing.step(disp, ten)
            if self.homing.done:
                for k in range(3):
                    self.zeros[k] = float(self.hw.servo_bus.tendons[k].to_counts(
                        self.homing.zero_mm[k], self.zeros[k]))
            else:
                self._write_mm(goals)
        elif r is not None and self.homed and not self.supervisor.faulted and \
                self.desired_pull is not None:
            # the command is written every period (as ros2_control's write()): a write the
            # servos lost, or refused while their bus watchdog had lapsed, heals itself
            goals = self.bus.goals_for(self.desired_pull, self.zeros)
            if any(r.servos[i].goal != g for i, g in goals.items()):
                self._write_mm(self.desired_pull)
        self._heaters(t)
        if self.supervisor.faulted and not self.supervisor.safe:
            self._safe_state(t)
        self._tracker_check(t)
        return self._estimate(r, t)

    def _tracker_check(self, t: float) -> None:
        age = self.tracker.age(t)
        if self.tracker.fresh(t):
            self.tracker_warn = ''
            self.tracker_stale_wall = None
            return
        if self.tracker.received > 0 and self.tracker_stale_wall is None:
            self.tracker_stale_wall = time.time()
        seen = 'never seen' if math.isinf(age) else f'stale ({age:.2f} s)'
        self.tracker_warn = f'tracker {seen}: the model estimate is published'
        if self.hw.tracker.required and self.homed and self.tracker.received > 0:
            self._fault('tracker_dropout_required', f'{self.tracker_warn}, and the episode '
                        f'needs the tracker (tracker.required)', 'tracker', t)

    def _estimate(self, r: object, t: float) -> ArmState | None:
        st = self.board_state
        temps = np.asarray(st.temperatures, float) if st is not None else \
            np.full(3 * self.n, self.ambient)
        bad = ~np.isfinite(temps)
        if bad.any():                 # an open / shorted thermistor: its last good value
            prev = self.state.temperature_c if self.state is not None else \
                np.full(3 * self.n, self.ambient)
            temps = np.where(bad, prev, temps)
        if r is None:
            if self.state is None:
                return None
            s = self.state
            s.valid, s.t = False, t
            s.temperature_c = temps
            s.homed = self.homed
            return s
        disp, goal, ten = tendon_state(self.hw.servo_bus, r, self.zeros)
        est = self.estimator.update(disp, temps)
        eq = est.eq
        model_tip = np.asarray(eq.tip_position, float)
        model_q = quaternion_xyzw(np.asarray(eq.tip_rotation, float))
        tip, q, src = self.tracker.tip(t, model_tip, model_q)
        self.state = ArmState(
            t=t, displacement_mm=np.maximum(disp - self.offset, 0.0),
            command_mm=np.maximum(goal - self.offset, 0.0), tension=ten,
            temperature_c=temps,
            setpoint_c=np.asarray([c.setpoint_c for c in st.channels]) if st is not None
            else np.zeros(3 * self.n),
            duty=np.asarray(st.duties, float) if st is not None else np.zeros(3 * self.n),
            stiffness=est.stiffness, eq=eq, tip_mm=tip, tip_quat=q, tip_source=src,
            homed=self.homed, valid=True, servo=dict(r.servos))
        return self.state

    # clearing ---------------------------------------------------------------------------
    def clear_fault(self) -> str:
        """Clear the latched fault once the devices answer again; '' or why not.

        See :func:`origami_ros.hardware.arm_recovery.clear_fault`: nothing moves, the arm
        resumes from where it is measured.
        """
        return clear_fault(self)

    # health -----------------------------------------------------------------------------
    def statuses(self, t: float | None = None) -> list[Status]:
        """The ``/diagnostics`` statuses (:func:`origami_ros.hardware.arm_status.arm_statuses`)."""
        return arm_statuses(self, time.monotonic() if t is None else t)
