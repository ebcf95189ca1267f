"""Thermoplastic VSJ model: stiffness-temperature curve, its inverse, heater lag, safe setpoints.

Pure numpy, no ROS. Parameters live in ``config/thermal.yaml`` (:meth:`ThermalParams.from_config`).

Stiffness curve (choice documented here)
---------------------------------------
The VSJs are a PLA-like thermoplastic: glassy and rigid at room temperature, rubbery above the
glass transition. The curve maps temperature ``T`` (°C) to the model's relative stiffness:

* ``T <= t_rigid`` (25 °C, ambient): ``s_rigid`` = 2.5 (glassy plateau);
* ``T >= t_soft`` (75 °C): ``s_soft`` = 0.4 (rubbery plateau);
* in between a *warped smoothstep*::

      u = (T - t_rigid) / (t_soft - t_rigid)          in [0, 1]
      v = u ** p,   p = ln(1/2) / ln(u_g),   u_g = (t_glass - t_rigid) / (t_soft - t_rigid)
      f = 3 v**2 - 2 v**3                              (smoothstep, 0 -> 1)
      s = s_rigid - (s_rigid - s_soft) * f

  The warp puts the half-way point of the transition (``s = (s_rigid + s_soft)/2`` = 1.45) exactly
  at the glass transition ``t_glass`` = 60 °C (the "midpoint" definition of Tg); the steepest
  descent is a few degrees above it (about 63 °C for the default parameters).

Why this and not a plain logistic: the warped smoothstep reaches both plateaus *exactly* (a
logistic only approaches them, so "2.5 at ambient" and "0.4 from 75 °C" would hold only
approximately or need renormalising with a kink), it is C1 everywhere (zero slope where it joins
the plateaus, so a joint heated to 75 °C settles on 0.4 quickly instead of crawling along a tail),
it is strictly decreasing on ``(t_rigid, t_soft)`` (``df/du = 6 v (1 - v) p u**(p-1) > 0``), and it
has a closed-form inverse (the inverse smoothstep is ``v = 1/2 - sin(asin(1 - 2 f) / 3)``), so the
scheduler's stiffness -> temperature map is exact and vectorised.

Heater
------
Each VSJ's temperature follows its heater setpoint as a first-order lag with time constant
``tau`` (default 5 s). For a setpoint held constant over a step ``dt`` the exact discretisation is
``T <- T + (T_set - T) (1 - exp(-dt / tau))``, independent of the step size (two steps of
``dt/2`` equal one step of ``dt``). Setpoints are limited to the safe heater range
``[setpoint_min, setpoint_max]`` (default 20-90 °C); :func:`clamp_setpoints` reports which were
clamped so the node can warn.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import numpy as np

from origami_ros.locate import config_defaults, load_config

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ['ThermalParams', 'stiffness_from_temperature', 'temperature_for_stiffness',
           'heater_step', 'heater_response', 'clamp_setpoints', 'ThermalState']


@dataclass(frozen=True)
@config_defaults('thermal', 'thermal')
class ThermalParams:
    """Parameters of the thermal model (°C, s, model stiffness units).

    The defaults are ``config/thermal.yaml``'s (which documents each), read on import.
    """

    ambient: float
    t_rigid: float
    t_glass: float
    t_soft: float
    s_rigid: float
    s_soft: float
    tau: float
    setpoint_min: float
    setpoint_max: float

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise ValueError(f'thermal parameter {f.name} must be a finite number, got {v!r}')
        if not self.t_rigid < self.t_glass < self.t_soft:
            raise ValueError(f'thermal parameters need t_rigid < t_glass < t_soft, got '
                             f'{self.t_rigid}, {self.t_glass}, {self.t_soft}')
        if not 0 < self.s_soft < self.s_rigid:
            raise ValueError(f'thermal parameters need 0 < s_soft < s_rigid, got '
                             f'{self.s_soft}, {self.s_rigid}')
        if not self.tau > 0:
            raise ValueError(f'thermal parameter tau must be > 0 s, got {self.tau}')
        if not self.setpoint_min < self.setpoint_max:
            raise ValueError('thermal parameters need setpoint_min < setpoint_max')

    @property
    def warp(self) -> float:
        """Exponent ``p`` that puts the half-way stiffness at ``t_glass``."""
        ug = (self.t_glass - self.t_rigid) / (self.t_soft - self.t_rigid)
        return math.log(0.5) / math.log(ug)

    @classmethod
    def from_config(cls, cfg: dict | None = None, **overrides: float | None) -> ThermalParams:
        """From ``config/thermal.yaml`` (or the given dict), then keyword overrides (None ignored).

        Missing keys take the defaults (the shipped file's); unknown keys are an error (typos).
        """
        if cfg is None:
            cfg = load_config('thermal')
        cfg = dict(cfg.get('thermal', cfg))
        known = {f.name for f in fields(cls)}
        unknown = set(cfg) - known
        if unknown:
            raise ValueError(f'unknown thermal parameter(s) {sorted(unknown)}; known: '
                             f'{sorted(known)}')
        cfg.update({k: v for k, v in overrides.items() if v is not None})
        return cls(**{k: float(v) for k, v in cfg.items()})


_DEFAULT = ThermalParams()


def _p(params: ThermalParams | None) -> ThermalParams:
    return _DEFAULT if params is None else params


def stiffness_from_temperature(T: ArrayLike, params: ThermalParams | None = None) -> np.ndarray:
    """Stiffness of a VSJ at temperature ``T`` (°C, scalar or array).

    Monotonically non-increasing, strictly decreasing on ``(t_rigid, t_soft)``, in
    ``[s_soft, s_rigid]``.
    """
    pr = _p(params)
    T = np.asarray(T, dtype=np.float64)
    if np.isnan(T).any():
        raise ValueError('temperature contains NaN')
    u = np.clip((T - pr.t_rigid) / (pr.t_soft - pr.t_rigid), 0.0, 1.0)
    v = u ** pr.warp
    f = v * v * (3.0 - 2.0 * v)
    return np.clip(pr.s_rigid - (pr.s_rigid - pr.s_soft) * f, pr.s_soft, pr.s_rigid)


def temperature_for_stiffness(S: ArrayLike, params: ThermalParams | None = None) -> np.ndarray:
    """Inverse of the curve: the temperature (°C) at which a VSJ has stiffness ``S``.

    Vectorised. ``S = s_rigid`` gives ``t_rigid`` (no heating), ``S = s_soft`` gives ``t_soft``
    (the lowest temperature that is fully soft). Raises ``ValueError`` naming the offending
    entries if any ``S`` is NaN or outside ``[s_soft, s_rigid]`` (a rounding tolerance of 1e-9 is
    accepted and clipped).
    """
    pr = _p(params)
    S = np.asarray(S, dtype=np.float64)
    eps = 1e-9
    bad = ~np.isfinite(S) | (S < pr.s_soft - eps) | (S > pr.s_rigid + eps)
    if bad.any():
        idx = np.flatnonzero(bad.reshape(-1))
        vals = S.reshape(-1)[idx]
        raise ValueError(
            f'stiffness must be finite and in [{pr.s_soft}, {pr.s_rigid}]; got '
            + ', '.join(f'{v:g} (index {i})' for i, v in zip(idx[:8], vals[:8])))
    f = (pr.s_rigid - np.clip(S, pr.s_soft, pr.s_rigid)) / (pr.s_rigid - pr.s_soft)
    f = np.clip(f, 0.0, 1.0)
    v = 0.5 - np.sin(np.arcsin(1.0 - 2.0 * f) / 3.0)      # inverse smoothstep
    v = np.clip(v, 0.0, 1.0)
    u = v ** (1.0 / pr.warp)
    return pr.t_rigid + (pr.t_soft - pr.t_rigid) * u


def heater_step(T: ArrayLike, T_set: ArrayLike, dt: float, tau: float) -> np.ndarray:
    """Advance temperatures ``T`` towards setpoints ``T_set`` over ``dt`` s.

    Exact first-order lag with time constant ``tau`` s, the setpoint held over the step.
    """
    if not (dt >= 0 and math.isfinite(dt)):
        raise ValueError(f'dt must be finite and >= 0, got {dt}')
    if not (tau > 0 and math.isfinite(tau)):
        raise ValueError(f'tau must be finite and > 0, got {tau}')
    T = np.asarray(T, dtype=np.float64)
    T_set = np.asarray(T_set, dtype=np.float64)
    return T + (T_set - T) * (-math.expm1(-dt / tau))


def heater_response(T0: ArrayLike, T_set: ArrayLike, t: ArrayLike, tau: float) -> np.ndarray:
    """Analytic step response: temperature ``t`` s after the setpoint jumped to ``T_set``."""
    T0 = np.asarray(T0, dtype=np.float64)
    return T_set + (T0 - T_set) * np.exp(-np.asarray(t, dtype=np.float64) / tau)


def clamp_setpoints(T_set: ArrayLike, lo: float = _DEFAULT.setpoint_min,
                    hi: float = _DEFAULT.setpoint_max) -> tuple[np.ndarray, np.ndarray]:
    """Clamp heater setpoints into the safe range ``[lo, hi]`` °C.

    Returns ``(clamped, mask)`` where ``mask`` marks the entries that were changed. NaN is not
    clamped silently: it raises ``ValueError`` (reject such input before calling).
    """
    T_set = np.asarray(T_set, dtype=np.float64)
    if np.isnan(T_set).any():
        raise ValueError('setpoints contain NaN')
    if not lo < hi:
        raise ValueError(f'setpoint range needs lo < hi, got [{lo}, {hi}]')
    out = np.clip(T_set, lo, hi)
    return out, out != T_set


class ThermalState:
    """Temperatures of ``n`` VSJs with their setpoints (a small convenience for the simulator)."""

    def __init__(self, n: int, params: ThermalParams | None = None,
                 initial_stiffness: ArrayLike | None = None):
        self.params = _p(params)
        self.n = int(n)
        if initial_stiffness is None:
            T0 = np.full(self.n, self.params.ambient)
        else:
            s = np.broadcast_to(np.asarray(initial_stiffness, float), (self.n,))
            T0 = temperature_for_stiffness(s, self.params)
        self.temperature = np.array(T0, dtype=np.float64)
        self.setpoint = self.temperature.copy()

    def reset(self) -> None:
        """All joints and heaters back to ambient."""
        self.temperature[:] = self.params.ambient
        self.setpoint[:] = self.params.ambient

    def set_setpoints(self, T_set: ArrayLike) -> np.ndarray:
        """Set (clamped) setpoints; returns the mask of clamped entries."""
        out, mask = clamp_setpoints(T_set, self.params.setpoint_min, self.params.setpoint_max)
        if out.shape != (self.n,):
            raise ValueError(f'expected {self.n} setpoints, got shape {out.shape}')
        self.setpoint[:] = out
        return mask

    def step(self, dt: float, tau: float | None = None) -> np.ndarray:
        """Advance the temperatures by ``dt`` s (time constant ``tau`` s, default the params').

        Returns:
            The temperatures (n,) in °C after the step (the state's own array).
        """
        self.temperature[:] = heater_step(self.temperature, self.setpoint, dt,
                                          self.params.tau if tau is None else tau)
        return self.temperature

    @property
    def stiffness(self) -> np.ndarray:
        """Stiffness (n,) of every joint at its current temperature."""
        return stiffness_from_temperature(self.temperature, self.params)
