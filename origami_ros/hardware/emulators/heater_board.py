"""The heater board, emulated: protocol v1 (``docs/heater_protocol.md``) on the emulated arm.

The firmware's behaviour as the protocol document specifies it:

* a temperature loop per channel at the board's own rate (every :meth:`tick`): duty =
  feed-forward ``(setpoint - ambient) / gain`` + ``kp * (setpoint - T)``, clipped to [0, 1];
* the plant: each joint's temperature relaxes towards ``ambient + gain * duty`` with time
  constant ``tau_plant = tau * (1 + kp * gain)``, so that, unsaturated, the closed loop follows
  a setpoint with the arm file's first-order lag ``tau`` (the simulator's thermal model);
* thermistors: a 10 kOhm NTC (B = 3950) on a 10 kOhm pull-up into a 12-bit ADC, converted
  back; an open one reads the ``T_OPEN`` sentinel, a shorted one ``T_SHORT``, and the channel is
  switched off with its flag set; the arm file's ``temperature_noise_c`` is added;
* the heater supply: off unless enabled by SET; any latched fault (watchdog, over-temperature
  at ``hard_max_c``) opens it until CLEAR_FAULTS; the watchdog lapses when no valid frame came
  for ``watchdog_ms``.

Faults (:meth:`HeaterBoardEmulator.inject`, on one channel): ``wire_broken`` (no heating
power), ``runaway`` (the channel's switch stuck on: full power while the supply is on),
``thermistor_open``, ``thermistor_short``; and ``silent`` (the board stops answering; its
watchdog then switches everything off).
"""
from __future__ import annotations

import math
import struct

import numpy as np

from origami_ros.hardware import heater_protocol as hp
from origami_ros.hardware.emulators.world import EmulatedArm

__all__ = ['HeaterBoardEmulator', 'HEATER_FAULTS']

HEATER_FAULTS = ('wire_broken', 'runaway', 'thermistor_open', 'thermistor_short', 'silent')
FIRMWARE = 0x0100


class HeaterBoardEmulator:
    """See the module docstring.

    Args:
        world: the emulated arm (its temperatures are this board's plant).
        tau: closed-loop time constant, s (default: the arm file's thermal ``tau``).
        watchdog_ms: power-up watchdog (the host sets its own).
        hard_max_c: the board's own over-temperature cut.
        gain: full-duty temperature rise above ambient, degC.
        kp: proportional gain, 1/degC.
    """

    #: the firmware's loop period, s (the plant is integrated in steps of at most this)
    LOOP_S = 0.005

    def __init__(self, world: EmulatedArm, tau: float | None = None, watchdog_ms: int = 500,
                 hard_max_c: float = 120.0, gain: float = 400.0, kp: float = 0.05):
        self.world = world
        self.n = 3 * world.n
        self.tau = float(world.thermal.tau if tau is None else tau)
        self.gain, self.kp = float(gain), float(kp)
        self.tau_plant = self.tau * (1.0 + self.kp * self.gain)
        self.watchdog_ms = int(watchdog_ms)
        self.hard_max_c = float(hard_max_c)
        self.setpoint = np.full(self.n, world.ambient)
        self.duty = np.zeros(self.n)
        self.enabled = False
        self.watchdog_lapsed = False
        self.overtemp = False
        self.faults: dict[str, set[int]] = {}
        self.parser = hp.FrameParser()
        self.last_frame: float | None = None
        self.t0: float | None = None
        self.t_last: float | None = None
        self.frames = 0
        self.nacks = 0

    # faults -----------------------------------------------------------------------------
    def inject(self, fault: str, channel: int = 0) -> None:
        """Inject ``fault`` on ``channel``."""
        if fault not in HEATER_FAULTS:
            raise ValueError(f'unknown heater fault {fault!r} (known: {HEATER_FAULTS})')
        self.faults.setdefault(fault, set()).add(int(channel))

    def repair(self) -> None:
        """A person fixed it: every injected fault removed."""
        self.faults.clear()

    def _has(self, fault: str, k: int) -> bool:
        return k in self.faults.get(fault, ())

    @property
    def fault_latched(self) -> bool:
        """A latched fault (watchdog or over-temperature) keeps the supply open."""
        return self.watchdog_lapsed or self.overtemp

    # the plant and the loop --------------------------------------------------------------
    def _raw_reading(self, k: int, T: float) -> int:
        if self._has('thermistor_open', k):
            return hp.T_OPEN
        if self._has('thermistor_short', k):
            return hp.T_SHORT
        s = self.world.arm.sensors.temperature_noise_c
        if s > 0:
            T = T + float(self.world.rng.normal(0.0, s))
        return hp.centi(T)

    def tick(self, now: float) -> None:
        """Advance the plant to ``now`` and run the loop once (the board's own clock)."""
        if self.t0 is None:
            self.t0 = self.t_last = now
            self.last_frame = now
        dt_all = max(0.0, min(now - self.t_last, 2.0))
        self.t_last = now
        if self.last_frame is not None and now - self.last_frame > self.watchdog_ms / 1e3 \
                and self.enabled:
            self.watchdog_lapsed = True
        # the firmware's loop runs every LOOP_S whatever this process's scheduling did
        n_sub = max(1, int(np.ceil(dt_all / self.LOOP_S)))
        dt = dt_all / n_sub
        w = self.world
        ks = np.arange(self.n)
        runaway = np.array([self._has('runaway', k) for k in ks])
        broken = np.array([self._has('wire_broken', k) for k in ks])
        sensor_bad = np.array([self._has('thermistor_open', k) or
                               self._has('thermistor_short', k) for k in ks])
        decay = math.exp(-dt / self.tau_plant)
        with w.temp_lock:
            T = w.temperature
            for _ in range(n_sub):
                if np.any(T > self.hard_max_c):
                    self.overtemp = True
                supply = self.enabled and not self.fault_latched
                if supply:
                    sp = self.setpoint
                    d = np.clip((sp - w.ambient) / self.gain + self.kp * (sp - T), 0.0, 1.0)
                    d[sensor_bad] = 0.0
                    d[runaway] = 1.0                      # the switch is stuck on
                else:
                    d = np.zeros(self.n)
                self.duty[:] = d
                target = w.ambient + self.gain * np.where(broken, 0.0, d)
                T[:] = target + (T - target) * decay

    # the wire ---------------------------------------------------------------------------
    def feed(self, data: bytes, now: float) -> bytes:
        """Bytes from the host -> the reply bytes."""
        out = bytearray()
        for f in self.parser.feed(data):
            if 'silent' in self.faults:
                continue
            out += self._reply(f, now)
        return bytes(out)

    def _nack(self, f: hp.Frame, code: int) -> bytes:
        self.nacks += 1
        return hp.encode_frame(hp.MsgType.NACK, bytes([f.type, code]), f.seq)

    def _reply(self, f: hp.Frame, now: float) -> bytes:
        if not f.crc_ok:
            return self._nack(f, hp.Nack.BAD_CRC)
        if f.version != hp.PROTOCOL_VERSION:
            return self._nack(f, hp.Nack.BAD_VERSION)
        self.frames += 1
        self.last_frame = now                      # any valid frame feeds the watchdog
        t = f.type
        if t == hp.MsgType.HELLO:
            info = hp.BoardInfo(hp.PROTOCOL_VERSION, FIRMWARE, self.n, self.watchdog_ms,
                                self.hard_max_c)
            return hp.encode_frame(hp.MsgType.HELLO_REPLY, hp.encode_hello_reply(info), f.seq)
        if t == hp.MsgType.SET:
            try:
                enable, sp = hp.decode_set(f.payload)
            except ValueError:
                return self._nack(f, hp.Nack.BAD_LENGTH)
            if len(sp) != self.n:
                return self._nack(f, hp.Nack.BAD_LENGTH)
            if enable and any(not 0.0 <= v <= self.hard_max_c for v in sp):
                return self._nack(f, hp.Nack.OUT_OF_RANGE)
            if enable and self.fault_latched:
                return self._nack(f, hp.Nack.FAULTED)
            self.enabled = bool(enable)
            if enable:
                self.setpoint[:] = sp
        elif t == hp.MsgType.SET_WATCHDOG:
            if len(f.payload) != 2:
                return self._nack(f, hp.Nack.BAD_LENGTH)
            ms = struct.unpack('<H', f.payload)[0]
            if not 50 <= ms <= 5000:
                return self._nack(f, hp.Nack.OUT_OF_RANGE)
            self.watchdog_ms = ms
        elif t == hp.MsgType.CLEAR_FAULTS:
            self.watchdog_lapsed = self.overtemp = False
            self.enabled = False
        elif t != hp.MsgType.GET_STATE:
            return self._nack(f, hp.Nack.UNKNOWN_TYPE)
        return hp.encode_frame(hp.MsgType.STATE, self._state_payload(now), f.seq)

    def _state_payload(self, now: float) -> bytes:
        w = self.world
        supply = self.enabled and not self.fault_latched
        flags = (supply << 0) | (self.watchdog_lapsed << 1) | (self.overtemp << 2) | \
            (self.fault_latched << 3)
        chans, raw = [], []
        with w.temp_lock:
            for k in range(self.n):
                T = float(w.temperature[k])
                cf = (self._has('thermistor_open', k) << 0) | \
                    (self._has('thermistor_short', k) << 1) | ((self.duty[k] > 0) << 2) | \
                    ((T > self.hard_max_c) << 3)
                chans.append(hp.ChannelState(T, float(self.setpoint[k]) if supply else 0.0,
                                             float(self.duty[k]), cf))
                raw.append(self._raw_reading(k, T))
        up = int((now - (self.t0 or now)) * 1000)
        return hp.encode_state(hp.BoardState(flags, up, tuple(chans)), raw)
