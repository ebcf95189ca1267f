"""The heater board: its driver over ``pyserial`` and the host's own checks. No rclpy.

The board closes the temperature loop of every VSJ (a PC cannot: USB and scheduling add tens to
hundreds of ms); the host sends setpoints and reads temperatures, duty and faults
(``docs/heater_protocol.md``). :class:`HeaterBoard` is one request / one reply at a time:
:meth:`~HeaterBoard.hello` (protocol version and channel count checked), the watchdog set and read
back, then every period :meth:`~HeaterBoard.set` (enable + the 3N setpoints -> the board's
STATE). A reply that does not come within ``read_timeout_ms``, has a bad CRC, the wrong
sequence number or version, raises :class:`HeaterCommError` with ``kind`` ``timeout``,
``corrupt`` or ``port``.

:class:`HeaterMonitor` is the host's check of what the board reports, independent of the
board's own protections (as 3-D printer firmware checks its heaters):

* ``thermistor_open`` / ``thermistor_short``: a reading outside
  ``[thermistor_min_c, thermistor_max_c]`` (or the board's sentinel / flag for it);
* ``heater_runaway``: a reading above ``hard_max_c``, or above setpoint + ``runaway_margin_c``
  while still rising over ``runaway_window_s`` (a setpoint just lowered is cooling, not a
  runaway);
* ``heater_no_rise``: while heating (below setpoint by more than ``hysteresis_c`` with the
  board enabled) the reading must rise ``no_rise_c`` within ``watch_period_s`` (the window
  restarts at every such rise): a broken wire or a heater off its joint.
"""
from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

from origami_ros.hardware import heater_protocol as hp
from origami_ros.hardware.config import HeaterBoardConfig

__all__ = ['HeaterCommError', 'HeaterBoard', 'HeaterMonitor', 'HeaterFault']


class HeaterCommError(RuntimeError):
    """No valid reply: ``kind`` is ``timeout``, ``corrupt``, ``port`` or ``refused``."""

    def __init__(self, kind: str, text: str):
        super().__init__(text)
        self.kind = kind


class HeaterBoard:
    """The board on its serial port (see the module docstring).

    Args:
        cfg: the board configuration; ``cfg.port`` must be set.
        n_channels: channels expected (3N).

    Raises:
        HeaterCommError: no port given (kind ``refused``).
    """

    def __init__(self, cfg: HeaterBoardConfig, n_channels: int):
        if not cfg.port:
            raise HeaterCommError('refused', 'heater board: no port given (set '
                                             'heater_board.port or --heater-port); nothing is '
                                             'opened by default')
        self.cfg = cfg
        self.n = int(n_channels)
        self.ser = None
        self.seq = 0
        self.parser = hp.FrameParser()
        self.info: hp.BoardInfo | None = None
        self.last_ok: float | None = None

    def open(self) -> hp.BoardInfo:
        """Open the port, say HELLO, set the watchdog and read it back.

        Raises:
            HeaterCommError: the port, the protocol version, the channel count or the watchdog.
        """
        import serial  # noqa: PLC0415 - pyserial, only when a board is opened

        try:
            self.ser = serial.Serial(self.cfg.port, self.cfg.baud, timeout=0,
                                     write_timeout=max(0.5, self.cfg.read_timeout_ms / 1e3))
        except (serial.SerialException, OSError, ValueError) as e:
            raise HeaterCommError('port', f'heater board: cannot open {self.cfg.port}: {e}') \
                from None
        self.ser.reset_input_buffer()
        info = self.hello()
        if info.protocol != hp.PROTOCOL_VERSION:
            raise HeaterCommError('refused', f'heater board speaks protocol {info.protocol}, '
                                             f'this host {hp.PROTOCOL_VERSION}')
        if info.channels != self.n:
            raise HeaterCommError('refused', f'heater board has {info.channels} channels, the '
                                             f'arm has {self.n} joints')
        self.request(hp.MsgType.SET_WATCHDOG, self.cfg.watchdog_ms.to_bytes(2, 'little'))
        info = self.hello()
        if info.watchdog_ms != self.cfg.watchdog_ms:
            raise HeaterCommError('refused', f'heater board watchdog reads {info.watchdog_ms} '
                                             f'ms, set {self.cfg.watchdog_ms} ms')
        self.info = info
        return info

    def close(self) -> None:
        """Close the port(s) and stop what this object started."""
        if self.ser is not None:
            try:
                self.ser.close()
            except Exception:
                pass

    def reopen(self) -> hp.BoardInfo:
        """Close and open again (after the board was unplugged or rebooted)."""
        self.close()
        self.parser = hp.FrameParser()
        return self.open()

    # requests ---------------------------------------------------------------------------
    def request(self, msg_type: int, payload: bytes = b'') -> hp.Frame:
        """Send one frame, wait for its reply (same SEQ).

        Raises:
            HeaterCommError: timeout, corrupt reply, NACK (kind ``refused``), port error.
        """
        import serial  # noqa: PLC0415

        self.seq = (self.seq + 1) & 0xFF
        frame = hp.encode_frame(msg_type, payload, self.seq)
        deadline = time.monotonic() + self.cfg.read_timeout_ms / 1e3
        try:
            self.ser.write(frame)
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise HeaterCommError('timeout', f'heater board: no reply within '
                                                     f'{self.cfg.read_timeout_ms:g} ms')
                self.ser.timeout = min(left, 0.005)
                data = self.ser.read(max(1, self.ser.in_waiting))
                for f in self.parser.feed(data):
                    if not f.crc_ok:
                        raise HeaterCommError('corrupt', 'heater board: reply with a bad CRC')
                    if f.version != hp.PROTOCOL_VERSION:
                        raise HeaterCommError('corrupt', f'heater board: reply of protocol '
                                                         f'version {f.version}')
                    if f.seq != self.seq:
                        continue                        # a late reply to an earlier request
                    if f.type == hp.MsgType.NACK:
                        code = f.payload[1] if len(f.payload) > 1 else 0
                        raise HeaterCommError('refused', f'heater board refused type '
                                                         f'0x{msg_type:02x}: '
                                                         f'{hp.Nack.NAMES.get(code, code)}')
                    self.last_ok = time.monotonic()
                    return f
        except (serial.SerialException, OSError) as e:
            raise HeaterCommError('port', f'heater board {self.cfg.port}: port error: {e}') \
                from None

    def hello(self) -> hp.BoardInfo:
        """HELLO -> the board's :class:`~origami_ros.hardware.heater_protocol.BoardInfo`."""
        f = self.request(hp.MsgType.HELLO)
        try:
            return hp.decode_hello_reply(f.payload)
        except ValueError as e:
            raise HeaterCommError('corrupt', f'heater board: {e}') from None

    def _state(self, f: hp.Frame) -> hp.BoardState:
        if f.type != hp.MsgType.STATE:
            raise HeaterCommError('corrupt', f'heater board: reply type 0x{f.type:02x}, '
                                             f'expected STATE')
        try:
            st = hp.decode_state(f.payload)
        except ValueError as e:
            raise HeaterCommError('corrupt', f'heater board: {e}') from None
        if len(st.channels) != self.n:
            raise HeaterCommError('corrupt', f'heater board: STATE of {len(st.channels)} '
                                             f'channels, expected {self.n}')
        return st

    def set(self, enable: bool, setpoints_c: Sequence[float]) -> hp.BoardState:
        """Enable (or not) and send the setpoints; the board's STATE."""
        sp = list(setpoints_c)
        if len(sp) != self.n or not all(math.isfinite(v) for v in sp):
            raise ValueError(f'heater board: need {self.n} finite setpoints, got {sp}')
        return self._state(self.request(hp.MsgType.SET, hp.encode_set(enable, sp)))

    def off(self) -> hp.BoardState:
        """Every heater off (supply disabled); the board's STATE (check ``enabled``)."""
        return self._state(self.request(hp.MsgType.SET, hp.encode_set(False, [0.0] * self.n)))

    def get_state(self) -> hp.BoardState:
        """GET_STATE -> the board's STATE."""
        return self._state(self.request(hp.MsgType.GET_STATE))

    def clear_faults(self) -> hp.BoardState:
        """CLEAR_FAULTS: the latched faults cleared, the supply left off; the STATE."""
        return self._state(self.request(hp.MsgType.CLEAR_FAULTS))


@dataclass(frozen=True)
class HeaterFault:
    """One finding of :class:`HeaterMonitor`."""

    name: str             # thermistor_open, thermistor_short, heater_runaway, heater_no_rise
    channel: int          # 0-based
    detail: str


class HeaterMonitor:
    """The host's checks of the board's readings (see the module docstring)."""

    def __init__(self, cfg: HeaterBoardConfig, n_channels: int):
        self.cfg = cfg
        self.n = int(n_channels)
        self.reset()

    def reset(self) -> None:
        """Forget the history (after a cleared fault)."""
        self._hist: list[deque] = [deque() for _ in range(self.n)]
        self._watch: list[tuple[float, float] | None] = [None] * self.n

    def update(self, state: hp.BoardState, t: float) -> list[HeaterFault]:
        """Check one STATE received at ``t`` s; the faults found (empty: healthy)."""
        c = self.cfg
        out = []
        enabled = state.flag('enabled')
        for k, ch in enumerate(state.channels):
            T = ch.temperature_c
            sp = ch.setpoint_c
            h = self._hist[k]
            if ch.flag('thermistor_open') or (not math.isnan(T) and T < c.thermistor_min_c):
                out.append(HeaterFault('thermistor_open', k, f'reads {T:g} degC, below the '
                                       f'physical range [{c.thermistor_min_c:g}, '
                                       f'{c.thermistor_max_c:g}] (open thermistor)'))
                self._watch[k] = None
                continue
            if ch.flag('thermistor_short') or not T <= c.thermistor_max_c:
                out.append(HeaterFault('thermistor_short', k, f'reads {T:g} degC, above the '
                                       f'physical range [{c.thermistor_min_c:g}, '
                                       f'{c.thermistor_max_c:g}] (shorted thermistor)'))
                self._watch[k] = None
                continue
            h.append((t, T))
            while h and h[0][0] < t - c.runaway_window_s:
                h.popleft()
            rising = len(h) >= 2 and h[-1][1] - h[0][1] > 0.05 and \
                h[-1][0] - h[0][0] >= 0.5 * c.runaway_window_s
            if T > c.hard_max_c:
                out.append(HeaterFault('heater_runaway', k, f'{T:.1f} degC above the hard '
                                       f'maximum {c.hard_max_c:g} degC'))
            elif enabled and T > sp + c.runaway_margin_c and rising:
                out.append(HeaterFault('heater_runaway', k, f'{T:.1f} degC, {T - sp:.1f} degC '
                                       f'above its setpoint {sp:g} degC and still rising'))
            heating = enabled and T < sp - c.hysteresis_c
            if not heating:
                self._watch[k] = None
            elif self._watch[k] is None or T >= self._watch[k][1] + c.no_rise_c:
                self._watch[k] = (t, T)
            elif t - self._watch[k][0] >= c.watch_period_s:
                t0, T0 = self._watch[k]
                out.append(HeaterFault('heater_no_rise', k, f'heating for {t - t0:.1f} s '
                                       f'(setpoint {sp:g} degC) without a {c.no_rise_c:g} degC '
                                       f'rise: {T0:.1f} -> {T:.1f} degC (wire broken?)'))
        return out
