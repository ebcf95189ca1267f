"""The hardware configuration (``config/hardware.yaml``): servo bus, heater board, tracker, homing.

Every key is optional (a missing key is the shipped file's value) and every given key is checked;
a bad one raises :class:`ValueError` naming it (``servo_bus.tendons[2].direction must be +1 or
-1, got 0``). Nothing here opens a device. Units: mm, s, degC, ms where a key says ``_ms``.

Per tendon (:class:`TendonConfig`) the encoder maps to the tendon's displacement::

    displacement_mm = direction * (position - zero) / 4096 * 2 pi spool_radius_mm / gear

(4096 counts per motor revolution, ``gear`` motor turns per spool turn), so a positive
displacement always pulls the tendon.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from origami_ros.hardware.dxl_table import VELOCITY_UNIT_RPM

__all__ = ['TendonConfig', 'ServoBusConfig', 'HeaterBoardConfig', 'TrackerConfig',
           'HomingConfig', 'HardwareConfig', 'load_hardware_config', 'COUNTS_PER_REV',
           'SERVO_MODES']

COUNTS_PER_REV = 4096
#: Operating Mode register values of the X series
SERVO_MODES = {'extended_position': 4, 'current_based_position': 5}
BAUDS = (57600, 115200, 1000000, 2000000, 3000000, 4000000)


def _num(where: str, v: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f'{where} must be a finite number, got {v!r}')
    if not lo <= v <= hi:
        raise ValueError(f'{where} must be in [{lo:g}, {hi:g}], got {v!r}')
    return float(v)


def _int(where: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f'{where} must be an integer, got {v!r}')
    if not lo <= v <= hi:
        raise ValueError(f'{where} must be in [{lo}, {hi}], got {v!r}')
    return int(v)


def _build(cls: type, where: str, data: Any, checks: Mapping[str, Any]):
    """``cls(**data)`` after checking every key of ``data`` with ``checks[key](where.key, v)``.

    ``data`` is the given section already laid over the shipped one (:func:`_over`), so every
    field is there unless the shipped file lacks it too.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f'{where} must be a mapping, got {type(data).__name__}')
    known = {f.name for f in dataclasses.fields(cls)}
    out = {}
    for k, v in data.items():
        if k not in known:
            raise ValueError(f'{where}.{k}: unknown key (known: {", ".join(sorted(known))})')
        out[k] = checks[k](f'{where}.{k}', v) if k in checks else v
    missing = sorted(known - set(out))
    if missing:
        raise ValueError(f'{where}: missing {", ".join(missing)} (in neither the file nor '
                         f'{default_hardware_path()})')
    return cls(**out)


def _over(shipped: Any, given: Any) -> Any:
    """``given`` laid over ``shipped``: mappings key by key, equal-length lists item by item."""
    if given is None:
        return shipped
    if isinstance(shipped, Mapping) and isinstance(given, Mapping):
        return {**shipped, **{k: _over(shipped.get(k), v) for k, v in given.items()}}
    if isinstance(shipped, list) and isinstance(given, (list, tuple)) and \
            len(shipped) == len(given):
        return [_over(a, b) for a, b in zip(shipped, given)]
    return given


@functools.lru_cache(maxsize=4)
def _shipped(path: str) -> Mapping:
    """The shipped file's mapping (read once per path)."""
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as e:
        raise ValueError(f'hardware config {path}: cannot read it ({e})') from None
    if not isinstance(data, Mapping):
        raise ValueError(f'hardware config {path}: must be a mapping')
    return data


@dataclass(frozen=True)
class TendonConfig:
    """One tendon's servo: Dynamixel ID, spool, direction, gear and encoder zero."""

    id: int
    spool_radius_mm: float
    direction: int
    gear: float
    zero: int

    @property
    def mm_per_count(self) -> float:
        """Tendon displacement per encoder count (always > 0), mm."""
        return 2.0 * math.pi * self.spool_radius_mm / (COUNTS_PER_REV * self.gear)

    def to_mm(self, position: float, zero: float | None = None) -> float:
        """Displacement (mm) of a present position (counts), from ``zero`` (default: own)."""
        z = self.zero if zero is None else zero
        return self.direction * (float(position) - z) * self.mm_per_count

    def to_counts(self, displacement_mm: float, zero: float | None = None) -> int:
        """Goal position (counts, rounded) of a displacement (mm)."""
        z = self.zero if zero is None else zero
        return int(round(z + self.direction * float(displacement_mm) / self.mm_per_count))


def _tendon(where: str, d: Any) -> TendonConfig:
    def direction(w: str, v: Any) -> Any:
        if v not in (1, -1) or isinstance(v, bool):
            raise ValueError(f'{w} must be +1 or -1, got {v!r}')
        return int(v)
    return _build(TendonConfig, where, d, {
        'id': lambda w, v: _int(w, v, 0, 252),
        'spool_radius_mm': lambda w, v: _num(w, v, 1.0, 100.0),
        'direction': direction,
        'gear': lambda w, v: _num(w, v, 0.01, 1000.0),
        'zero': lambda w, v: _int(w, v, -2**31, 2**31 - 1)})


def _tendons(where: str, v: Any) -> tuple[TendonConfig, ...]:
    if not isinstance(v, (list, tuple)) or len(v) != 3:
        raise ValueError(f'{where} must list 3 tendons, got {v!r}')
    out = tuple(_tendon(f'{where}[{i}]', d) for i, d in enumerate(v))
    ids = [t.id for t in out]
    if len(set(ids)) != 3:
        raise ValueError(f'{where}: servo IDs must differ, got {ids}')
    return out


def _port(where: str, v: Any) -> str:
    if not isinstance(v, str):
        raise ValueError(f'{where} must be a device path string, got {v!r}')
    return v


@dataclass(frozen=True)
class ServoBusConfig:
    """The Dynamixel bus (Protocol 2.0) of the three tendon servos."""

    port: str
    baud: int
    latency_timer_ms: float
    mode: str
    bus_watchdog_ms: int
    return_delay_us: int
    comm_fail_periods: int
    current_unit_ma: float
    max_current_limit: int
    tension_per_amp: float
    position_jump_mm: float
    profile_velocity_mm_s: float
    tendons: tuple[TendonConfig, ...]

    @property
    def mode_value(self) -> int:
        """The Operating Mode register value."""
        return SERVO_MODES[self.mode]

    def profile_velocity_units(self, tendon: TendonConfig) -> int:
        """The Profile Velocity register value that caps ``tendon``'s speed.

        The cap is ``profile_velocity_mm_s`` of tendon (0: the servo's own top speed).
        """
        if self.profile_velocity_mm_s <= 0:
            return 0
        rpm = self.profile_velocity_mm_s / tendon.mm_per_count / COUNTS_PER_REV * 60.0
        return max(1, int(round(rpm / VELOCITY_UNIT_RPM)))

    @property
    def watchdog_units(self) -> int:
        """The Bus Watchdog register value (20 ms units)."""
        return int(round(self.bus_watchdog_ms / 20.0))

    def current_limit_units(self, force_limit: float) -> int:
        """Current Limit register value for the arm's force limit (tension, model units)."""
        amps = force_limit / self.tension_per_amp
        return int(round(amps * 1000.0 / self.current_unit_ma))


def _servo_checks():
    def mode(w: str, v: Any) -> Any:
        if v not in SERVO_MODES:
            raise ValueError(f'{w} must be one of {sorted(SERVO_MODES)}, got {v!r}')
        return v

    def baud(w: str, v: Any) -> Any:
        if v not in BAUDS:
            raise ValueError(f'{w} must be one of {list(BAUDS)}, got {v!r}')
        return int(v)

    def watchdog(w: str, v: Any) -> Any:
        v = _int(w, v, 20, 2540)
        if v % 20:
            raise ValueError(f'{w} must be a multiple of 20 ms (the register unit), got {v}')
        return v
    return {'port': _port, 'baud': baud, 'mode': mode, 'bus_watchdog_ms': watchdog,
            'latency_timer_ms': lambda w, v: _num(w, v, 0.5, 100.0),
            'return_delay_us': lambda w, v: _int(w, v, 0, 508),
            'comm_fail_periods': lambda w, v: _int(w, v, 1, 100),
            'current_unit_ma': lambda w, v: _num(w, v, 0.1, 100.0),
            'max_current_limit': lambda w, v: _int(w, v, 1, 2047),
            'tension_per_amp': lambda w, v: _num(w, v, 1e-6, 1e6),
            'position_jump_mm': lambda w, v: _num(w, v, 0.1, 1000.0),
            'profile_velocity_mm_s': lambda w, v: _num(w, v, 0.0, 1000.0),
            'tendons': _tendons}


@dataclass(frozen=True)
class HeaterBoardConfig:
    """The heater board (docs/heater_protocol.md) and the host's checks of its readings."""

    port: str
    baud: int
    watchdog_ms: int
    read_timeout_ms: float
    comm_fail_s: float
    hard_max_c: float
    runaway_margin_c: float
    runaway_window_s: float
    no_rise_c: float
    watch_period_s: float
    hysteresis_c: float
    thermistor_min_c: float
    thermistor_max_c: float


def _heater_checks():
    return {'port': _port,
            'baud': lambda w, v: _int(w, v, 9600, 4000000),
            'watchdog_ms': lambda w, v: _int(w, v, 50, 5000),
            'read_timeout_ms': lambda w, v: _num(w, v, 1.0, 1000.0),
            'comm_fail_s': lambda w, v: _num(w, v, 0.005, 10.0),
            'hard_max_c': lambda w, v: _num(w, v, 30.0, 300.0),
            'runaway_margin_c': lambda w, v: _num(w, v, 1.0, 100.0),
            'runaway_window_s': lambda w, v: _num(w, v, 0.05, 60.0),
            'no_rise_c': lambda w, v: _num(w, v, 0.1, 50.0),
            'watch_period_s': lambda w, v: _num(w, v, 0.05, 600.0),
            'hysteresis_c': lambda w, v: _num(w, v, 0.1, 50.0),
            'thermistor_min_c': lambda w, v: _num(w, v, -100.0, 100.0),
            'thermistor_max_c': lambda w, v: _num(w, v, 30.0, 400.0)}


@dataclass(frozen=True)
class TrackerConfig:
    """The tip tracker: topic and frame, the fixed transform to ``base_link``, the age limit."""

    topic: str
    frame_id: str
    translation_m: tuple[float, float, float]
    rotation_xyzw: tuple[float, float, float, float]
    max_age_s: float
    required: bool


def _vec(n: int, unit: bool = False):
    def check(w: str, v: Any) -> Any:
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise ValueError(f'{w} must be {n} numbers, got {v!r}')
        out = tuple(_num(f'{w}[{i}]', x) for i, x in enumerate(v))
        if unit and abs(math.sqrt(sum(x * x for x in out)) - 1.0) > 1e-3:
            raise ValueError(f'{w} must be a unit quaternion (x, y, z, w), got {v!r}')
        return out
    return check


def _tracker_checks():
    def text(w: str, v: Any) -> Any:
        if not isinstance(v, str) or not v.strip():
            raise ValueError(f'{w} must be a non-empty string, got {v!r}')
        return v

    def flag(w: str, v: Any) -> Any:
        if not isinstance(v, bool):
            raise ValueError(f'{w} must be true or false, got {v!r}')
        return v
    return {'topic': text, 'frame_id': text, 'translation_m': _vec(3),
            'rotation_xyzw': _vec(4, unit=True),
            'max_age_s': lambda w, v: _num(w, v, 0.001, 60.0), 'required': flag}


@dataclass(frozen=True)
class HomingConfig:
    """Homing: slack first, then pull until the tension passes a threshold (the zero)."""

    slack_mm: float
    step_mm: float
    threshold_tension: float
    max_travel_mm: float


@dataclass(frozen=True)
class JogConfig:
    """``origami-jog``'s step sizes."""

    step_mm: float
    max_step_mm: float


@dataclass(frozen=True)
class HardwareConfig:
    """The whole file."""

    servo_bus: ServoBusConfig
    heater_board: HeaterBoardConfig
    tracker: TrackerConfig
    homing: HomingConfig
    jog: JogConfig

    @classmethod
    def from_dict(cls, data: Mapping | None, source: str = 'hardware config') -> HardwareConfig:
        """Build and check a configuration from a parsed mapping laid over the shipped file.

        A key ``data`` leaves out is the shipped ``config/hardware.yaml``'s value (a tendon's:
        the shipped tendon's at the same place), the one place the defaults are written.

        Raises:
            ValueError: a bad key or value, named.
        """
        data = data or {}
        if not isinstance(data, Mapping):
            raise ValueError(f'{source}: must be a mapping')
        known = {'servo_bus', 'heater_board', 'tracker', 'homing', 'jog'}
        for k in data:
            if k not in known:
                raise ValueError(f'{source}: unknown section {k!r} (known: {sorted(known)})')
        try:
            data = _over(_shipped(str(default_hardware_path())), data)
            hb = _build(HeaterBoardConfig, 'heater_board', data.get('heater_board'),
                        _heater_checks())
            if not hb.thermistor_min_c < hb.thermistor_max_c:
                raise ValueError('heater_board.thermistor_min_c must be below thermistor_max_c')
            pos = {'slack_mm': lambda w, v: _num(w, v, 0.0, 100.0),
                   'step_mm': lambda w, v: _num(w, v, 0.01, 10.0),
                   'threshold_tension': lambda w, v: _num(w, v, 1e-6, 10.0),
                   'max_travel_mm': lambda w, v: _num(w, v, 0.1, 200.0)}
            jog = {'step_mm': lambda w, v: _num(w, v, 0.01, 10.0),
                   'max_step_mm': lambda w, v: _num(w, v, 0.01, 10.0)}
            return cls(servo_bus=_build(ServoBusConfig, 'servo_bus', data.get('servo_bus'),
                                        _servo_checks()),
                       heater_board=hb,
                       tracker=_build(TrackerConfig, 'tracker', data.get('tracker'),
                                      _tracker_checks()),
                       homing=_build(HomingConfig, 'homing', data.get('homing'), pos),
                       jog=_build(JogConfig, 'jog', data.get('jog'), jog))
        except ValueError as e:
            raise ValueError(f'{source}: {e}') from None

    def with_ports(self, servo_port: str | None = None,
                   heater_port: str | None = None) -> HardwareConfig:
        """A copy with the ports set (None: keep)."""
        sb, hb = self.servo_bus, self.heater_board
        if servo_port is not None:
            sb = dataclasses.replace(sb, port=str(servo_port))
        if heater_port is not None:
            hb = dataclasses.replace(hb, port=str(heater_port))
        return dataclasses.replace(self, servo_bus=sb, heater_board=hb)


def default_hardware_path() -> Path:
    """``config/hardware.yaml`` of the package."""
    from origami_ros.locate import config_dir  # noqa: PLC0415

    return config_dir() / 'hardware.yaml'


def load_hardware_config(path: str | os.PathLike | None = None) -> HardwareConfig:
    """The hardware configuration at ``path`` (None or '': ``config/hardware.yaml``).

    Raises:
        ValueError: unreadable file or a bad key (named).
    """
    p = Path(path) if path else default_hardware_path()
    try:
        data = yaml.safe_load(p.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ValueError(f'hardware config {p}: cannot read it ({e})') from None
    return HardwareConfig.from_dict(data, source=str(p))
