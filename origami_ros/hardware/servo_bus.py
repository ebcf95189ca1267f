"""The tendon servos: Dynamixel X series on one Protocol 2.0 bus, through ``dynamixel-sdk``.

:class:`ServoBus` is the driver (no rclpy): it opens the port with the SDK's ``PortHandler``
(subclassed only for the USB latency the packet timeout assumes and for a blocking wait instead of
the SDK's busy loop), pings the three IDs, checks the model numbers, writes and **reads back**
the registers that must hold before torque goes on (operating mode, current limit from the arm's
force limit, position limits, return delay, status return level, bus watchdog), enables torque
holding the present position, and then every control period

* :meth:`ServoBus.read`: one ``GroupSyncRead`` of the block torque enable .. present position
  (:data:`~origami_ros.hardware.dxl_table.STATE_BLOCK`) of all three servos, each status packet's
  error field kept (the SDK's group discards it, so the packets are received with the same
  ``PacketHandler.readRx`` the group uses);
* :meth:`ServoBus.write_goals`: one ``GroupSyncWrite`` of the three goal positions.

Conversions (per tendon: ID, spool radius, direction, gear, zero; :class:`TendonConfig`):
present position -> displacement (mm), goal position -> the command the servo applies (mm),
present current -> tension (``direction * I * tension_per_amp``, never below 0: a tendon cannot
push). A read that fails (timeout, corrupt status, port error) returns a :class:`BusRead` with
``ok`` false and why; :class:`CommWatch` turns ``comm_fail_periods`` such reads in a row into a
fault. The Bus Watchdog register makes the servos stop by themselves when this host goes silent
(a crashed or unplugged host); it needs a packet at least every ``bus_watchdog_ms``.
"""
from __future__ import annotations

import math
import select
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from origami_ros.hardware import dxl_table as T
from origami_ros.hardware.config import ServoBusConfig

__all__ = ['ServoError', 'ServoBus', 'ServoReading', 'BusRead', 'CommWatch', 'tendon_state',
           'EARLIER_WRITES']

#: how many goal writes before the last one a late status packet may show (ServoBus.was_written)
EARLIER_WRITES = 8


class ServoError(RuntimeError):
    """The bus or a servo refused: port, missing ID, wrong model, a register that did not hold."""


def _s32(b: Sequence[int]) -> int:
    return int.from_bytes(bytes(b[:4]), 'little', signed=True)


def _s16(b: Sequence[int]) -> int:
    return int.from_bytes(bytes(b[:2]), 'little', signed=True)


@dataclass(frozen=True)
class ServoReading:
    """One servo's block of one period (raw register values)."""

    id: int
    torque: bool
    hw_error: int
    goal: int
    current: int
    velocity: int
    position: int
    watchdog: int
    status_error: int

    @property
    def alert(self) -> bool:
        """The hardware-error alert (status error bit 7, or Hardware Error Status non-zero)."""
        return bool(self.status_error & T.ALERT_BIT) or self.hw_error != 0


@dataclass
class BusRead:
    """The outcome of one :meth:`ServoBus.read`.

    Attributes:
        ok: every servo answered with a valid status packet.
        servos: the readings of those that did (by ID).
        failure: ``''``, ``timeout``, ``corrupt`` or ``port``.
        detail: what failed, for the diagnostics.
        t: when it was read (``time.monotonic()``).
    """

    ok: bool
    servos: dict[int, ServoReading] = field(default_factory=dict)
    failure: str = ''
    detail: str = ''
    t: float = 0.0


def tendon_state(cfg: ServoBusConfig, read: BusRead, zeros: Sequence[float] | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Displacement (mm), applied goal (mm) and tension of each tendon of a complete read.

    Args:
        cfg: the bus configuration (tendon geometry, current unit, tension per ampere).
        read: a read with every servo.
        zeros: encoder zeros (counts) found by homing (default: the configured ones).

    Returns:
        ``(displacement_mm (3,), goal_mm (3,), tension (3,))``.
    """
    disp, goal, ten = np.zeros(3), np.zeros(3), np.zeros(3)
    for k, tc in enumerate(cfg.tendons):
        r = read.servos[tc.id]
        z = tc.zero if zeros is None else zeros[k]
        disp[k] = tc.to_mm(r.position, z)
        goal[k] = tc.to_mm(r.goal, z)
        amps = r.current * cfg.current_unit_ma * 1e-3
        ten[k] = max(0.0, tc.direction * amps * cfg.tension_per_amp)
    return disp, goal, ten


class CommWatch:
    """Consecutive failed reads -> a communication fault after ``periods`` of them."""

    def __init__(self, periods: int):
        self.periods = int(periods)
        self.failed = 0
        self.first_failure: float | None = None
        self.last_ok: float | None = None

    def update(self, ok: bool, t: float) -> bool:
        """Record one read; True when the failures reached ``periods`` (the fault)."""
        if ok:
            self.failed, self.first_failure, self.last_ok = 0, None, t
            return False
        if self.failed == 0:
            self.first_failure = t
        self.failed += 1
        return self.failed >= self.periods


def _port_handler_class():
    from dynamixel_sdk import PortHandler  # noqa: PLC0415 - optional until a bus is opened

    class LatencyPortHandler(PortHandler):
        """The SDK's PortHandler with the USB latency of the configuration in its timeouts.

        The SDK assumes a 16 ms FTDI latency timer (``LATENCY_TIMER``); on a U2D2 set to 1 ms
        (or a pseudo-terminal) that makes a lost status packet take 34 ms to notice. And its
        read loop spins on a non-blocking read: here an empty read waits up to 1 ms on the
        file descriptor first.
        """

        latency_ms = 16.0

        def setPacketTimeout(self, packet_length: int) -> None:
            self.packet_start_time = self.getCurrentTime()
            self.packet_timeout = (self.tx_time_per_byte * packet_length) + \
                (self.latency_ms * 2.0) + 2.0

        def readPort(self, length: int) -> bytes:
            if self.ser.in_waiting == 0:
                select.select([self.ser.fileno()], [], [], 0.001)
            return self.ser.read(length)

    return LatencyPortHandler


class ServoBus:
    """The three tendon servos on one bus (see the module docstring).

    Args:
        cfg: the bus configuration; ``cfg.port`` must be set.
        force_limit: the arm's force limit (tension, model units): sets the Current Limit.

    Raises:
        ServoError: no port given, or the current limit for the force limit exceeds what the
            servo allows.
    """

    #: retries of a set-up read or write whose status packet was lost (not of the period's read)
    RETRIES = 2

    def __init__(self, cfg: ServoBusConfig, force_limit: float):
        if not cfg.port:
            raise ServoError('servo bus: no port given (set servo_bus.port or --port); nothing '
                             'is opened by default')
        self.cfg = cfg
        self.ids = [t.id for t in cfg.tendons]
        self.current_limit = cfg.current_limit_units(force_limit)
        if not 0 < self.current_limit <= cfg.max_current_limit:
            raise ServoError(f'servo bus: force_limit {force_limit:g} needs Current Limit '
                             f'{self.current_limit} (tension_per_amp {cfg.tension_per_amp:g}, '
                             f'{cfg.current_unit_ma:g} mA units), outside [1, '
                             f'{cfg.max_current_limit}]')
        self.port = None
        self.ph = None
        self.models: dict[int, int] = {}
        self.last: dict[int, ServoReading] = {}
        self.written: dict[int, int] = {}        # the goal position last written per ID
        self.earlier: dict[int, deque[int]] = {}  # the ones written before it (see was_written)

    # lifecycle ----------------------------------------------------------------------------
    def open(self) -> None:
        """Open the port and ping every servo (model numbers checked).

        Raises:
            ServoError: the port cannot be opened, an ID does not answer, or is not X series.
        """
        from dynamixel_sdk import PacketHandler  # noqa: PLC0415

        cls = _port_handler_class()
        cls.latency_ms = float(self.cfg.latency_timer_ms)
        self.port = cls(self.cfg.port)
        self.ph = PacketHandler(2.0)
        try:
            ok = self.port.openPort() and self.port.setBaudRate(self.cfg.baud)
        except Exception as e:  # serial.SerialException / OSError
            raise ServoError(f'servo bus: cannot open {self.cfg.port}: {e}') from None
        if not ok:
            raise ServoError(f'servo bus: cannot open {self.cfg.port} at {self.cfg.baud} baud')
        missing = []
        for i in self.ids:
            for _ in range(self.RETRIES + 1):
                model, res, err = self._call(self.ph.ping, i)
                if res == 0:
                    break
            if res != 0:
                missing.append(f'ID {i} ({self.ph.getTxRxResult(res)})')
                continue
            if model not in T.X_SERIES:
                raise ServoError(f'servo bus: ID {i} is model {model}, not an X-series servo '
                                 f'({sorted(T.X_SERIES.values())})')
            self.models[i] = model
        if missing:
            raise ServoError(f'servo bus {self.cfg.port}: no answer from {", ".join(missing)}')

    def close(self) -> None:
        """Close the port (torque is left as it is: the bus watchdog stops the servos)."""
        if self.port is not None and self.port.is_open:
            try:
                self.port.closePort()
            except Exception:
                pass

    def _call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """An SDK call; a port error (unplugged) becomes result -3001 (COMM_PORT_BUSY's kin)."""
        try:
            return fn(self.port, *args)
        except Exception as e:  # serial.SerialException, OSError, termios.error
            raise ServoError(f'servo bus {self.cfg.port}: port error: {e}') from None

    def _write(self, dxl_id: int, entry: tuple[int, int], value: int) -> None:
        fn = {1: self.ph.write1ByteTxRx, 2: self.ph.write2ByteTxRx, 4: self.ph.write4ByteTxRx}
        for _ in range(self.RETRIES + 1):     # set-up writes: a lost status packet is retried
            res, err = self._call(fn[entry[1]], dxl_id, entry[0],
                                  int(value) & (2**(8 * entry[1]) - 1))
            if res == 0:
                break
        if res != 0 or (err & 0x7F):
            why = self.ph.getTxRxResult(res) if res != 0 else self.ph.getRxPacketError(err)
            raise ServoError(f'servo ID {dxl_id}: writing {value} to address {entry[0]} '
                             f'failed: {why}')

    def read_register(self, dxl_id: int, entry: tuple[int, int]) -> int:
        """One register's value (unsigned).

        Raises:
            ServoError: no valid answer.
        """
        fn = {1: self.ph.read1ByteTxRx, 2: self.ph.read2ByteTxRx, 4: self.ph.read4ByteTxRx}
        for _ in range(self.RETRIES + 1):
            val, res, err = self._call(fn[entry[1]], dxl_id, entry[0])
            if res == 0:
                break
        if res != 0:
            raise ServoError(f'servo ID {dxl_id}: reading address {entry[0]} failed: '
                             f'{self.ph.getTxRxResult(res)}')
        return int(val)

    def expected_registers(self, dxl_id: int) -> dict[str, tuple[tuple[int, int], int]]:
        """The registers :meth:`configure` sets and :meth:`check_registers` verifies.

        Per servo: the Profile Velocity depends on its tendon's spool.
        """
        c = self.cfg
        tendon = next(t for t in c.tendons if t.id == dxl_id)
        return {'operating mode': (T.OPERATING_MODE, c.mode_value),
                'current limit': (T.CURRENT_LIMIT, self.current_limit),
                'return delay time': (T.RETURN_DELAY_TIME, c.return_delay_us // 2),
                'status return level': (T.STATUS_RETURN_LEVEL, 2),
                'profile velocity': (T.PROFILE_VELOCITY, c.profile_velocity_units(tendon)),
                'bus watchdog': (T.BUS_WATCHDOG, c.watchdog_units)}

    def configure(self) -> None:
        """Torque off, then write the expected registers (EEPROM needs torque off).

        Raises:
            ServoError: a write failed.
        """
        for i in self.ids:
            self._write(i, T.TORQUE_ENABLE, 0)
            self._write(i, T.BUS_WATCHDOG, 0)     # clears a lapsed watchdog (-1) too
            for name, (entry, value) in self.expected_registers(i).items():
                if name != 'bus watchdog':
                    self._write(i, entry, value)

    def check_registers(self) -> list[str]:
        """Every register that does not hold its expected value, read back (empty: all good).

        Besides :meth:`expected_registers`: the position limits must not cut the tendon range
        (extended position mode ignores them; current-based position mode too).
        """
        bad = []
        for i in self.ids:
            for name, (entry, value) in self.expected_registers(i).items():
                if name == 'bus watchdog':
                    continue            # armed with the torque (enable_torque)
                got = self.read_register(i, entry)
                if got != value:
                    bad.append(f'ID {i} {name} = {got}, expected {value}')
        return bad

    def enable_torque(self, goals: dict[int, int] | None = None) -> dict[int, ServoReading]:
        """Goal = present position (or ``goals``), torque on, bus watchdog armed; read back.

        Returns:
            The readings after torque on.

        Raises:
            ServoError: the registers do not hold, or torque did not come on.
        """
        bad = self.check_registers()
        if bad:
            raise ServoError('servo registers do not hold, torque stays off: ' + '; '.join(bad))
        r = self.read()
        if not r.ok:
            raise ServoError(f'servo bus: cannot read the present positions ({r.detail})')
        for i in self.ids:
            goal = r.servos[i].position if goals is None else int(goals[i])
            self._write(i, T.GOAL_POSITION, goal)
            self.note_written(i, goal)
            self._write(i, T.TORQUE_ENABLE, 1)
            self._write(i, T.BUS_WATCHDOG, self.cfg.watchdog_units)
        r = self.read()
        off = [i for i in self.ids if not r.ok or not r.servos[i].torque]
        if off:
            raise ServoError(f'servo bus: torque did not come on for ID(s) {off}')
        return r.servos

    def torque_off(self) -> None:
        """Torque off on every servo that answers (best effort)."""
        for i in self.ids:
            try:
                self._write(i, T.TORQUE_ENABLE, 0)
            except ServoError:
                pass

    def reboot(self, dxl_id: int) -> None:
        """Reboot one servo (clears its hardware error; torque off, multi-turn count lost)."""
        res, err = self._call(self.ph.reboot, dxl_id)
        if res != 0:
            raise ServoError(f'servo ID {dxl_id}: reboot failed: {self.ph.getTxRxResult(res)}')

    # every period -------------------------------------------------------------------------
    def read(self) -> BusRead:
        """One group sync read of every servo's state block (never raises)."""
        from dynamixel_sdk import COMM_RX_CORRUPT, COMM_SUCCESS, GroupSyncRead  # noqa: PLC0415

        start, length = T.STATE_BLOCK
        t = time.monotonic()
        try:
            g = GroupSyncRead(self.port, self.ph, start, length)
            for i in self.ids:
                g.addParam(i)
            res = g.txPacket()
            if res != COMM_SUCCESS:
                return BusRead(False, failure='port', t=t,
                               detail=f'sync read not sent: {self.ph.getTxRxResult(res)}')
            out: dict[int, ServoReading] = {}
            failed = []
            kind = ''
            for i in self.ids:
                data, res, err = self.ph.readRx(self.port, i, length)
                if res != COMM_SUCCESS or len(data) != length:
                    failed.append(f'ID {i}: {self.ph.getTxRxResult(res)}')
                    kind = kind or ('corrupt' if res == COMM_RX_CORRUPT else 'timeout')
                    continue
                out[i] = self._reading(i, data, err)
        except Exception as e:  # serial.SerialException, OSError: unplugged
            return BusRead(False, failure='port', t=t, detail=f'port error: {e}')
        self.last.update(out)
        if failed:
            return BusRead(False, out, kind, '; '.join(failed), t)
        return BusRead(True, out, t=t)

    @staticmethod
    def _reading(dxl_id: int, data: Sequence[int], err: int) -> ServoReading:
        o = T.offset
        return ServoReading(
            id=dxl_id, torque=bool(data[o(T.TORQUE_ENABLE)]),
            hw_error=int(data[o(T.HARDWARE_ERROR_STATUS)]),
            goal=_s32(data[o(T.GOAL_POSITION):]), current=_s16(data[o(T.PRESENT_CURRENT):]),
            velocity=_s32(data[o(T.PRESENT_VELOCITY):]),
            position=_s32(data[o(T.PRESENT_POSITION):]),
            watchdog=int(data[o(T.BUS_WATCHDOG)]), status_error=int(err))

    def write_goals(self, goals: dict[int, int]) -> str:
        """One group sync write of goal positions (counts by ID); '' or the port error."""
        from dynamixel_sdk import COMM_SUCCESS, GroupSyncWrite  # noqa: PLC0415

        try:
            g = GroupSyncWrite(self.port, self.ph, T.GOAL_POSITION[0], 4)
            for i, v in goals.items():
                g.addParam(i, list(int(v).to_bytes(4, 'little', signed=True)))
            res = g.txPacket()
        except Exception as e:  # unplugged
            return f'port error: {e}'
        if res == COMM_SUCCESS:
            for i, v in goals.items():
                self.note_written(i, int(v))
            return ''
        return self.ph.getTxRxResult(res)

    def note_written(self, dxl_id: int, goal: int) -> None:
        """Record a goal position written to ``dxl_id`` (the last one, and a few before it)."""
        prev = self.written.get(dxl_id)
        if prev is not None and prev != goal:
            self.earlier.setdefault(dxl_id, deque(maxlen=EARLIER_WRITES)).append(prev)
        self.written[dxl_id] = goal

    def was_written(self, dxl_id: int, goal: int) -> bool:
        """Whether ``goal`` is one of the :data:`EARLIER_WRITES` goals written before the last.

        A status packet carries no sequence number: one that comes after its read timed out is
        taken as the answer to a later read, and shows the goal register one or more writes
        behind. A reading whose goal is such an earlier write is a late reply, not a servo that
        lost its registers (a reboot also turns torque off, which is checked on its own).
        """
        return goal in self.earlier.get(dxl_id, ())

    def hold(self) -> str:
        """Goal = last present position of every servo (the safe state's tendons)."""
        if not self.last:
            return 'no present position known'
        return self.write_goals({i: r.position for i, r in self.last.items()})

    def goals_for(self, displacement_mm: Sequence[float],
                  zeros: Sequence[float] | None = None) -> dict[int, int]:
        """Goal positions (counts by ID) of three tendon displacements (mm)."""
        out = {}
        for k, tc in enumerate(self.cfg.tendons):
            z = tc.zero if zeros is None else zeros[k]
            v = float(displacement_mm[k])
            if not math.isfinite(v):
                raise ValueError(f'tendon {k + 1}: displacement {v} is not finite')
            out[tc.id] = tc.to_counts(v, z)
        return out
