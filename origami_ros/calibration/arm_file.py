"""The arm file: one physical arm's deviations from the nominal model, in a fixed YAML schema.

The schema (docs/spec/calibration.md, fixed: tools outside the package read and write it)::

    name: lab-arm-1
    n_modules: 5
    model: {kappa: 0.5, force_limit: 0.15}     # overrides of config/model.yaml
    thermal: {t_glass: 60.0, s_rigid: 2.5, s_soft: 0.4, tau: 5.0}  # of config/thermal.yaml
    stiffness_scale: [1.0, ...]     # 3N: joint k's stiffness = curve(T_k) * scale[k]
    tendon_offset_mm: [0.0, 0.0, 0.0]   # the motor pulls D + offset, kept in [0, d_max]
    sensors: {tip_noise_mm: 0.0, temperature_noise_c: 0.0, tension_noise_rel: 0.0}

Every key is optional; a missing key means the nominal value. Unknown keys, wrong lengths and
non-finite or out-of-range values are refused with the key named (a typo must not silently fall
back to the nominal arm).

Decisions:

* ``model`` may override any key of ``config/model.yaml`` (``phi_deg`` in degrees as there, and
  the ``solver`` block); the calibration fits only ``kappa`` and ``force_limit`` of it.
* The arm's physics (:meth:`ArmFile.forward_model`) widens the model's stiffness range to
  ``TRUE_STIFFNESS_RANGE`` (0.05–5.0) when ``stiffness_scale`` or the thermal curve can take a
  joint outside the nominal ``[s_min, s_max]``: a scaled joint is still a valid physical joint.
* :meth:`ArmFile.save` writes every key of the schema, in the schema's order, atomically.
"""
from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import yaml

from origami_ros.locate import config_dir, read_yaml_file

if TYPE_CHECKING:
    from origami_ros.model import ForwardModel
    from origami_ros.model.params import ModelParams
    from origami_ros.sim.thermal import ThermalParams

__all__ = ['ArmFile', 'SensorNoise', 'load_arm', 'nominal_arm_path', 'TRUE_STIFFNESS_RANGE']

#: Stiffness range (model units) the physics of a scaled arm is solved in: positive and wide
#: enough that curve * scale of any plausible arm (+-50 % around [0.4, 2.5]) is never clipped.
TRUE_STIFFNESS_RANGE = (0.05, 5.0)

_TOP_KEYS = ('name', 'n_modules', 'model', 'thermal', 'stiffness_scale', 'tendon_offset_mm',
             'sensors')


def nominal_arm_path() -> Path:
    """``config/arm/nominal.yaml`` of the package."""
    return config_dir() / 'arm' / 'nominal.yaml'


@dataclass(frozen=True)
class SensorNoise:
    """What the simulated sensors add (standard deviations; 0 = exact).

    Attributes:
        tip_noise_mm: std of each coordinate of the measured tip, mm.
        temperature_noise_c: std of each measured temperature, °C.
        tension_noise_rel: relative std of each measured tension (fraction).
    """

    tip_noise_mm: float = 0.0
    temperature_noise_c: float = 0.0
    tension_noise_rel: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f'arm file: sensors.{f.name} must be a finite number >= 0, '
                                 f'got {v!r}')

    @property
    def exact(self) -> bool:
        """No sensor adds noise."""
        return self.tip_noise_mm == self.temperature_noise_c == self.tension_noise_rel == 0.0


def _floats(key: str, value: Any, n: int) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as e:
        raise ValueError(f'arm file: {key} must be a list of {n} numbers, got {value!r}') from e
    if arr.size != n:
        raise ValueError(f'arm file: {key} must have {n} entries, got {arr.size}')
    if not np.isfinite(arr).all():
        raise ValueError(f'arm file: {key} has a non-finite entry: {arr.tolist()}')
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class ArmFile:
    """One arm, as the arm file describes it (nominal wherever the file is silent).

    Attributes:
        name: the arm's name.
        n_modules: number of modules N.
        model: overrides of ``config/model.yaml`` (keys as there).
        thermal: overrides of ``config/thermal.yaml``.
        stiffness_scale: 3N factors on the thermoplastic curve, one per joint.
        tendon_offset_mm: 3 offsets: the motor pulls ``D + offset`` (clipped to ``[0, d_max]``).
        sensors: the simulated sensors' noise.
    """

    name: str = 'nominal'
    n_modules: int = 5
    model: Mapping[str, Any] = field(default_factory=dict)
    thermal: Mapping[str, float] = field(default_factory=dict)
    stiffness_scale: tuple[float, ...] = ()
    tendon_offset_mm: tuple[float, ...] = (0.0, 0.0, 0.0)
    sensors: SensorNoise = field(default_factory=SensorNoise)

    def __post_init__(self) -> None:
        if not isinstance(self.n_modules, int) or isinstance(self.n_modules, bool) \
                or self.n_modules < 1:
            raise ValueError(f'arm file: n_modules must be a positive integer, '
                             f'got {self.n_modules!r}')
        scale = self.stiffness_scale or (1.0,) * (3 * self.n_modules)
        scale = _floats('stiffness_scale', scale, 3 * self.n_modules)
        if min(scale) <= 0.0:
            raise ValueError(f'arm file: stiffness_scale entries must be > 0, got {list(scale)}')
        object.__setattr__(self, 'stiffness_scale', scale)
        object.__setattr__(self, 'tendon_offset_mm',
                           _floats('tendon_offset_mm', self.tendon_offset_mm, 3))
        object.__setattr__(self, 'model', dict(self.model))
        object.__setattr__(self, 'thermal', dict(self.thermal))
        # validate the overrides now, so that a bad file fails when it is read
        self.nominal_model_params()
        self.thermal_params()

    # reading and writing -----------------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None, source: str = 'arm file') -> ArmFile:
        """An arm from the schema's mapping (a missing key is nominal).

        Raises:
            ValueError: unknown keys, wrong types or lengths, values out of range.
        """
        data = dict(data or {})
        unknown = set(data) - set(_TOP_KEYS)
        if unknown:
            raise ValueError(f'{source}: unknown keys {sorted(unknown)} '
                             f'(known: {list(_TOP_KEYS)})')
        sensors = data.get('sensors') or {}
        if not isinstance(sensors, Mapping):
            raise ValueError(f'{source}: sensors must be a mapping, got {sensors!r}')
        bad = set(sensors) - {f.name for f in fields(SensorNoise)}
        if bad:
            raise ValueError(f'{source}: unknown sensors keys {sorted(bad)}')
        for key in ('model', 'thermal'):
            if not isinstance(data.get(key) or {}, Mapping):
                raise ValueError(f'{source}: {key} must be a mapping, got {data[key]!r}')
        try:
            return cls(name=str(data.get('name', 'nominal')),
                       n_modules=data.get('n_modules', 5),
                       model=data.get('model') or {},
                       thermal=data.get('thermal') or {},
                       stiffness_scale=tuple(data.get('stiffness_scale') or ()),
                       tendon_offset_mm=tuple(data.get('tendon_offset_mm') or (0.0, 0.0, 0.0)),
                       sensors=SensorNoise(**sensors))
        except ValueError as e:
            raise ValueError(f'{source}: {e}'.replace('arm file: ', '')) from e

    @classmethod
    def load(cls, path: str | os.PathLike) -> ArmFile:
        """Read an arm file.

        Raises:
            FileNotFoundError: no such file.
            ValueError: not YAML, or not the schema (the message names the key).
        """
        data = read_yaml_file(path, 'arm file')
        return cls.from_dict(data, source=f'arm file {Path(path).expanduser()}')

    def to_dict(self) -> dict[str, Any]:
        """Every key of the schema, in its order (the model/thermal blocks in full)."""
        m = self.nominal_model_params()
        return {
            'name': self.name,
            'n_modules': self.n_modules,
            'model': {'kappa': float(m.kappa), 'force_limit': float(m.force_limit),
                      **self.model},
            'thermal': {f.name: float(getattr(self.thermal_params(), f.name))
                        for f in fields(self.thermal_params())},
            'stiffness_scale': [float(v) for v in self.stiffness_scale],
            'tendon_offset_mm': [float(v) for v in self.tendon_offset_mm],
            'sensors': {f.name: float(getattr(self.sensors, f.name))
                        for f in fields(self.sensors)},
        }

    def save(self, path: str | os.PathLike) -> Path:
        """Write the file atomically (never half a file); returns the path."""
        path = Path(path).expanduser()
        path.parent.mkdir(parents=True, exist_ok=True)
        text = yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + '.', suffix='.tmp')
        try:
            with os.fdopen(fd, 'w') as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    def with_values(self, **changes: Any) -> ArmFile:
        """A copy with top-level fields changed (validated again)."""
        return replace(self, **changes)

    # what the rest of the package uses ---------------------------------------------------------
    def nominal_model_params(self) -> ModelParams:
        """``config/model.yaml`` with this file's ``model`` overrides (nominal stiffness range)."""
        from origami_ros.model.params import ModelParams  # noqa: PLC0415 - light import

        over = dict(self.model)
        if 'phi_deg' in over:
            over['phi'] = math.radians(float(over.pop('phi_deg')))
        for k, v in over.items():
            if k != 'solver' and not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f'arm file: model.{k} must be a finite number, got {v!r}')
        for k in ('kappa', 'force_limit'):
            if k in over and not over[k] > 0:
                raise ValueError(f'arm file: model.{k} must be > 0, got {over[k]!r}')
        try:
            return ModelParams.from_config(**over)
        except (TypeError, ValueError) as e:
            raise ValueError(f'arm file: model: {e}') from e

    def thermal_params(self) -> ThermalParams:
        """``config/thermal.yaml`` with this file's ``thermal`` overrides."""
        from origami_ros.sim.thermal import ThermalParams  # noqa: PLC0415 - light import

        try:
            return ThermalParams.from_config(None, **dict(self.thermal))
        except (TypeError, ValueError) as e:
            raise ValueError(f'arm file: thermal: {e}') from e

    def model_params(self) -> ModelParams:
        """The arm's physics parameters.

        The nominal ones, its overrides, and a stiffness range wide enough for
        ``curve * stiffness_scale`` (see the module's decisions).
        """
        p = self.nominal_model_params()
        th = self.thermal_params()
        lo = th.s_soft * min(self.stiffness_scale)
        hi = th.s_rigid * max(self.stiffness_scale)
        if lo < p.s_min - 1e-12 or hi > p.s_max + 1e-12:
            p = replace(p, s_min=min(p.s_min, TRUE_STIFFNESS_RANGE[0]),
                        s_max=max(p.s_max, TRUE_STIFFNESS_RANGE[1]))
            if lo < p.s_min or hi > p.s_max:
                raise ValueError(f'arm file: stiffness_scale and the thermal curve give joint '
                                 f'stiffness in [{lo:g}, {hi:g}], outside the solvable '
                                 f'{TRUE_STIFFNESS_RANGE}')
        return p

    def forward_model(self) -> ForwardModel:
        """A :class:`~origami_ros.model.ForwardModel` of this arm's physics."""
        from origami_ros.model import ForwardModel  # noqa: PLC0415 - numba import is slow

        return ForwardModel(n_modules=self.n_modules, params=self.model_params())

    def stiffness(self, temperature_c: Sequence[float] | np.ndarray) -> np.ndarray:
        """Joint stiffness at the given 3N temperatures: ``curve(T_k) * stiffness_scale[k]``."""
        from origami_ros.sim.thermal import stiffness_from_temperature  # noqa: PLC0415

        T = np.asarray(temperature_c, dtype=float).reshape(-1)
        if T.size != 3 * self.n_modules:
            raise ValueError(f'expected {3 * self.n_modules} temperatures, got {T.size}')
        return stiffness_from_temperature(T, self.thermal_params()) * np.asarray(
            self.stiffness_scale)

    def pulled_mm(self, command_mm: Sequence[float] | np.ndarray) -> np.ndarray:
        """What the motors pull for a command: ``clip(D + tendon_offset_mm, 0, d_max)``, mm."""
        D = np.asarray(command_mm, dtype=float).reshape(-1)
        if D.size != 3:
            raise ValueError(f'expected 3 tendon displacements, got {D.size}')
        return np.clip(D + np.asarray(self.tendon_offset_mm), 0.0,
                       self.nominal_model_params().d_max)

    @property
    def is_nominal(self) -> bool:
        """Its physics is the nominal model's.

        The same model and thermal parameters, unit scales, zero offsets (sensors may be noisy).
        """
        from origami_ros.model.params import ModelParams  # noqa: PLC0415 - light import
        from origami_ros.sim.thermal import ThermalParams  # noqa: PLC0415

        return (self.model_params() == ModelParams.from_config()
                and self.thermal_params() == ThermalParams.from_config()
                and set(self.stiffness_scale) == {1.0} and not any(self.tendon_offset_mm))

def load_arm(path: str | os.PathLike | None = None) -> ArmFile:
    """The arm file at ``path``; ``None`` or ``''``: ``config/arm/nominal.yaml``."""
    return ArmFile.load(path or nominal_arm_path())

