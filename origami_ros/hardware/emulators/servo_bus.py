"""A Dynamixel X-series bus (Protocol 2.0) of three servos, backed by the emulated arm.

It speaks the wire protocol, written here from ROBOTIS' Protocol 2.0 description and
independent of ``dynamixel-sdk`` (the driver side): instruction packets ``FF FF FD 00 | ID |
LEN_L LEN_H | INST | params | CRC_L CRC_H`` with byte stuffing (``FF FF FD`` -> ``FF FF FD FD``
inside a packet) and the CRC-16 of polynomial 0x8005; PING, READ, WRITE, REBOOT, SYNC READ and
SYNC WRITE; status packets (instruction 0x55) with the error field (bit 7: hardware alert).

Each servo has the X-series control table entries of :mod:`origami_ros.hardware.dxl_table`:
EEPROM (mode, limits, return delay, ...) writable only with torque off (else an access error),
torque enable, the bus watchdog (when the host is silent longer than it, the servo stops: goal =
present position, the register reads 255 and goal writes are ignored until it is written 0),
hardware error status (a set bit turns torque off and raises the alert), reboot (RAM back to
defaults, torque off, the multi-turn count lost: the present position comes back within one
turn). The motor: with torque on it goes to its goal at its speed (the Profile Velocity register,
capped by the no-load speed, ``no_load_rpm``: XM430-W350 at 12 V, 46 rev/min, i.e. 48 mm/s of
tendon on a 10 mm spool) unless the tendon stalls it at the force limit
(:class:`~origami_ros.hardware.emulators.world.EmulatedArm`); with torque off the tendon's
tension unwinds the spool to slack. Present current = tension / tension_per_amp; Present
Velocity and Moving follow the motion.

Faults (:meth:`ServoBusEmulator.inject`): ``silent`` (instructions are executed, no status
packet comes back), ``corrupt`` (status packets with a wrong CRC), ``hw_error`` (overload on one
servo), ``reboot`` (one servo reboots); unplugging is the :class:`PtyDevice`'s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from origami_ros.hardware import dxl_table as T
from origami_ros.hardware.config import ServoBusConfig, TendonConfig
from origami_ros.hardware.crc import crc16_msb
from origami_ros.hardware.emulators.world import EmulatedArm

__all__ = ['ServoBusEmulator', 'crc16', 'add_stuffing', 'remove_stuffing', 'SERVO_FAULTS']

HEADER = b'\xff\xff\xfd\x00'
INST_PING, INST_READ, INST_WRITE, INST_REBOOT = 0x01, 0x02, 0x03, 0x08
INST_STATUS, INST_SYNC_READ, INST_SYNC_WRITE = 0x55, 0x82, 0x83
BROADCAST = 0xFE
ERR_RESULT, ERR_INSTRUCTION, ERR_CRC, ERR_RANGE, ERR_LENGTH, ERR_ACCESS = 1, 2, 3, 4, 5, 7
SERVO_FAULTS = ('silent', 'corrupt', 'hw_error', 'reboot')


def crc16(data: bytes, crc: int = 0) -> int:
    """Protocol 2.0's CRC-16: polynomial 0x8005, initial 0, not reflected, no final XOR."""
    return crc16_msb(data, 0x8005, crc)


def add_stuffing(body: bytes) -> bytes:
    """``FF FF FD`` -> ``FF FF FD FD`` (applied from the instruction byte on)."""
    out = bytearray()
    for b in body:
        out.append(b)
        if len(out) >= 3 and out[-3:] == b'\xff\xff\xfd':
            out.append(0xFD)
    return bytes(out)


def remove_stuffing(body: bytes) -> bytes:
    """The inverse of :func:`add_stuffing`."""
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if len(out) >= 3 and out[-3:] == b'\xff\xff\xfd' and i + 1 < len(body) and \
                body[i + 1] == 0xFD:
            i += 1
        i += 1
    return bytes(out)


def status_packet(dxl_id: int, error: int, params: bytes = b'') -> bytes:
    """A complete status packet (stuffed, with its CRC)."""
    body = add_stuffing(bytes([INST_STATUS, error]) + params)
    pkt = HEADER + bytes([dxl_id, (len(body) + 2) & 0xFF, (len(body) + 2) >> 8]) + body
    c = crc16(pkt)
    return pkt + bytes([c & 0xFF, c >> 8])


def _defaults(dxl_id: int) -> bytearray:
    r = bytearray(256)

    def put(entry: tuple[int, int], v: int) -> None:
        r[entry[0]:entry[0] + entry[1]] = int(v).to_bytes(entry[1], 'little', signed=v < 0)
    put(T.MODEL_NUMBER, T.XM430_W350)
    put(T.FIRMWARE_VERSION, 52)
    put(T.ID, dxl_id)
    put(T.BAUD_RATE, 3)
    put(T.RETURN_DELAY_TIME, 250)
    put(T.OPERATING_MODE, 3)
    put(T.TEMPERATURE_LIMIT, 80)
    put(T.MAX_VOLTAGE_LIMIT, 160)
    put(T.MIN_VOLTAGE_LIMIT, 95)
    put(T.CURRENT_LIMIT, 1193)
    put(T.MAX_POSITION_LIMIT, 4095)
    put(T.SHUTDOWN, 0x34)
    put(T.STATUS_RETURN_LEVEL, 2)
    put(T.PRESENT_INPUT_VOLTAGE, 120)
    put(T.PRESENT_TEMPERATURE, 30)
    return r


@dataclass
class EmulatedServo:
    """One servo: its registers and its motor's physical position (counts, never reset)."""

    index: int
    tendon: TendonConfig
    true_zero: float
    physical: float
    regs: bytearray = field(default_factory=bytearray)
    turn_offset: float = 0.0          # reported position = physical + turn_offset
    watchdog_lapsed: bool = False
    last_packet: float = 0.0

    def get(self, entry: tuple[int, int]) -> int:
        signed = entry in (T.PRESENT_CURRENT, T.PRESENT_VELOCITY, T.PRESENT_POSITION,
                           T.GOAL_POSITION, T.HOMING_OFFSET)
        return int.from_bytes(self.regs[entry[0]:entry[0] + entry[1]], 'little', signed=signed)

    def put(self, entry: tuple[int, int], v: int) -> None:
        n = entry[1]
        v = int(v)
        self.regs[entry[0]:entry[0] + n] = (v % (1 << (8 * n))).to_bytes(n, 'little')

    @property
    def torque(self) -> bool:
        return bool(self.regs[T.TORQUE_ENABLE[0]])

    def pull_of(self, physical: float) -> float:
        """Tendon pull (mm from the true zero) at a physical motor position."""
        return self.tendon.direction * (physical - self.true_zero) * self.tendon.mm_per_count

    def physical_of(self, pull_mm: float) -> float:
        return self.true_zero + self.tendon.direction * pull_mm / self.tendon.mm_per_count


class ServoBusEmulator:
    """Three servos on one bus (see the module docstring).

    Args:
        world: the emulated arm.
        cfg: the bus as configured (IDs, tendon geometry, units); the emulator's motors use the
            same geometry.
        slack_mm: how slack each tendon is at power-up (the host finds the zero by homing).
        true_zero: each motor's encoder position (counts) of the tendon's true zero.
        no_load_rpm: the motors' top speed (the Profile Velocity register can only lower it).
    """

    def __init__(self, world: EmulatedArm, cfg: ServoBusConfig,
                 slack_mm: float = 2.0, true_zero: tuple[float, ...] = (1811.0, -2437.0, 901.0),
                 no_load_rpm: float = 46.0):
        self.world = world
        self.cfg = cfg
        self.no_load_rpm = float(no_load_rpm)
        self._t_physics: float | None = None
        self.servos: dict[int, EmulatedServo] = {}
        for k, tc in enumerate(cfg.tendons):
            s = EmulatedServo(k, tc, float(true_zero[k]), 0.0, _defaults(tc.id))
            s.physical = s.physical_of(-slack_mm)
            self.servos[tc.id] = s
            self._update_present(s)
        self.buf = bytearray()
        self.faults: dict[str, int | None] = {}
        self.packets = 0
        self.crc_errors = 0
        self.now = 0.0

    # faults -----------------------------------------------------------------------------
    def inject(self, fault: str, servo_id: int | None = None) -> None:
        """Inject ``silent``, ``corrupt``, ``hw_error`` or ``reboot`` (on ``servo_id``)."""
        if fault not in SERVO_FAULTS:
            raise ValueError(f'unknown servo fault {fault!r} (known: {SERVO_FAULTS})')
        sid = servo_id if servo_id is not None else self.cfg.tendons[0].id
        if fault == 'hw_error':
            s = self.servos[sid]
            s.put(T.HARDWARE_ERROR_STATUS, 1 << 5)          # overload
            s.put(T.TORQUE_ENABLE, 0)                        # Shutdown: torque off
            self._physics()
        elif fault == 'reboot':
            self._reboot(self.servos[sid])
        else:
            self.faults[fault] = sid

    def repair(self) -> None:
        """The person fixed it: status packets flow and are intact again."""
        self.faults.clear()

    # physics ----------------------------------------------------------------------------
    def _update_present(self, s: EmulatedServo) -> None:
        s.put(T.PRESENT_POSITION, int(round(s.physical + s.turn_offset)))

    def _speed_counts_s(self, s: EmulatedServo) -> float:
        """The motor's speed toward its goal: Profile Velocity (0: none) capped by no-load."""
        rpm = self.no_load_rpm
        pv = s.get(T.PROFILE_VELOCITY)
        if pv > 0:
            rpm = min(rpm, pv * T.VELOCITY_UNIT_RPM)
        return rpm / 60.0 * 4096.0

    def _physics(self) -> None:
        """Motors toward their goals at their speed since the last call.

        A taut tendon may stall a motor at the force limit; torque-off tendons unwind.
        """
        w = self.world
        dt = 0.0 if self._t_physics is None else max(0.0, self.now - self._t_physics)
        self._t_physics = self.now
        cap = []
        before = {i: s.physical for i, s in self.servos.items()}
        for s in self.servos.values():
            if s.torque:
                goal_phys = s.get(T.GOAL_POSITION) - s.turn_offset
                step = self._speed_counts_s(s) * dt
                target = s.physical + max(-step, min(step, goal_phys - s.physical))
                w.set_pull(s.index, s.pull_of(target))
                cap.append(s.get(T.CURRENT_LIMIT) * self.cfg.current_unit_ma * 1e-3
                           * self.cfg.tension_per_amp)
            else:
                w.set_pull(s.index, min(s.pull_of(s.physical), 0.0))   # unwound to slack
        w.set_force_cap(min(cap) if cap else math.inf)
        ach = w.achieved_pull_mm()
        ten = w.tension()
        for i, s in self.servos.items():
            s.physical = s.physical_of(ach[s.index])
            self._update_present(s)
            amps = ten[s.index] / self.cfg.tension_per_amp if s.torque else 0.0
            s.put(T.PRESENT_CURRENT, int(round(s.tendon.direction * amps * 1e3
                                               / self.cfg.current_unit_ma)))
            vel = (s.physical - before[i]) / dt if dt > 0 else 0.0      # counts/s
            s.put(T.PRESENT_VELOCITY, int(round(vel / 4096.0 * 60.0 / T.VELOCITY_UNIT_RPM)))
            moving = s.torque and abs(s.get(T.GOAL_POSITION) - s.turn_offset - s.physical) > 1
            s.put(T.MOVING, int(moving))

    @property
    def moving(self) -> bool:
        """A torque-on motor is still on its way to its goal (its Moving register)."""
        return any(s.torque and s.get(T.MOVING) for s in self.servos.values())

    def _reboot(self, s: EmulatedServo) -> None:
        s.regs = _defaults(s.tendon.id)
        s.watchdog_lapsed = False
        self._physics()                           # torque off: unwound
        ph = s.physical + s.turn_offset
        s.turn_offset += (ph % 4096) - ph         # the multi-turn count is lost
        self._update_present(s)

    def tick(self, now: float) -> None:
        """The servos' own clock: motion toward the goals, the bus watchdog."""
        self.now = now
        if self.moving:
            self._physics()
        for s in self.servos.values():
            wd = s.regs[T.BUS_WATCHDOG[0]]
            if 0 < wd < 255 and s.torque and now - s.last_packet > wd * 0.020:
                s.put(T.GOAL_POSITION, s.get(T.PRESENT_POSITION))   # stop where it is
                s.put(T.BUS_WATCHDOG, 255)
                s.watchdog_lapsed = True

    # the wire ---------------------------------------------------------------------------
    def feed(self, data: bytes, now: float) -> bytes:
        """Bytes from the host -> the status packets they produce."""
        self.now = now
        self.buf.extend(data)
        out = bytearray()
        while True:
            i = self.buf.find(HEADER)
            if i < 0:
                del self.buf[:max(0, len(self.buf) - 3)]
                break
            del self.buf[:i]
            if len(self.buf) < 7:
                break
            length = self.buf[5] | (self.buf[6] << 8)
            total = 7 + length
            if length < 3 or total > 1024:
                del self.buf[:4]
                continue
            if len(self.buf) < total:
                break
            pkt = bytes(self.buf[:total])
            del self.buf[:total]
            out += self._packet(pkt)
        return bytes(out)

    def _packet(self, pkt: bytes) -> bytes:
        dxl_id = pkt[4]
        crc = pkt[-2] | (pkt[-1] << 8)
        if crc16(pkt[:-2]) != crc:
            self.crc_errors += 1
            return self._status(dxl_id, ERR_CRC) if dxl_id in self.servos else b''
        self.packets += 1
        for s in self.servos.values():          # any packet on the bus feeds the watchdog
            s.last_packet = self.now
        body = remove_stuffing(pkt[7:-2])
        inst, params = body[0], body[1:]
        if inst == INST_SYNC_READ:
            return self._sync_read(params)
        if inst == INST_SYNC_WRITE:
            self._sync_write(params)
            return b''
        if dxl_id not in self.servos:
            return b''
        s = self.servos[dxl_id]
        if inst == INST_PING:
            return self._status(dxl_id, 0, s.regs[0:3])
        if inst == INST_READ:
            if len(params) != 4:
                return self._status(dxl_id, ERR_LENGTH)
            addr, n = params[0] | params[1] << 8, params[2] | params[3] << 8
            if addr + n > 256:
                return self._status(dxl_id, ERR_RANGE)
            if addr + n > T.PRESENT_CURRENT[0]:
                self._physics()
            return self._status(dxl_id, 0, bytes(s.regs[addr:addr + n]))
        if inst == INST_WRITE:
            if len(params) < 3:
                return self._status(dxl_id, ERR_LENGTH)
            addr = params[0] | params[1] << 8
            return self._status(dxl_id, self._write(s, addr, params[2:]))
        if inst == INST_REBOOT:
            reply = self._status(dxl_id, 0)
            self._reboot(s)
            return reply
        return self._status(dxl_id, ERR_INSTRUCTION)

    def _write(self, s: EmulatedServo, addr: int, data: bytes) -> int:
        if addr + len(data) > 256:
            return ERR_RANGE
        if addr < T.TORQUE_ENABLE[0] and s.torque:
            return ERR_ACCESS                         # EEPROM is locked while torque is on
        if addr <= T.TORQUE_ENABLE[0] < addr + len(data) and data[T.TORQUE_ENABLE[0] - addr] \
                and s.get(T.HARDWARE_ERROR_STATUS):
            return ERR_RESULT                         # no torque until rebooted
        if addr <= T.BUS_WATCHDOG[0] < addr + len(data):
            v = data[T.BUS_WATCHDOG[0] - addr]
            if s.watchdog_lapsed and v != 0:
                return ERR_RANGE                      # clear it with 0 first
            if v == 0:
                s.watchdog_lapsed = False
        if s.watchdog_lapsed and addr <= T.GOAL_POSITION[0] < addr + len(data):
            return ERR_RESULT                         # goals ignored after a lapse
        moves = T.GOAL_POSITION[0] in range(addr, addr + len(data)) or \
            T.TORQUE_ENABLE[0] in range(addr, addr + len(data))
        if moves:
            self._physics()                 # the motion so far, toward the old goal
        s.regs[addr:addr + len(data)] = data
        if moves:
            self._physics()                 # torque on/off takes effect now
        return 0

    def _sync_read(self, params: bytes) -> bytes:
        if len(params) < 5:
            return b''
        addr, n = params[0] | params[1] << 8, params[2] | params[3] << 8
        self._physics()
        out = bytearray()
        for dxl_id in params[4:]:
            s = self.servos.get(dxl_id)
            if s is None or addr + n > 256:
                continue
            out += self._status(dxl_id, 0, bytes(s.regs[addr:addr + n]))
        return bytes(out)

    def _sync_write(self, params: bytes) -> None:
        if len(params) < 4:
            return
        addr, n = params[0] | params[1] << 8, params[2] | params[3] << 8
        rest = params[4:]
        for j in range(0, len(rest) - n, n + 1):
            s = self.servos.get(rest[j])
            if s is not None:
                self._write(s, addr, rest[j + 1:j + 1 + n])

    def _status(self, dxl_id: int, error: int, params: bytes = b'') -> bytes:
        if 'silent' in self.faults:
            return b''
        s = self.servos[dxl_id]
        if s.get(T.HARDWARE_ERROR_STATUS):
            error |= T.ALERT_BIT
        pkt = status_packet(dxl_id, error, params)
        if 'corrupt' in self.faults:
            pkt = pkt[:-1] + bytes([pkt[-1] ^ 0x5A])
        return pkt

    # for tests and the jog tool's emulated mode ------------------------------------------
    def true_pull_mm(self) -> list[float]:
        """Each tendon's true pull (mm from its true zero)."""
        return [s.pull_of(s.physical) for s in self.servos.values()]
