"""The arm file as a parameter vector, and what the arm's sensors read for it, with derivatives.

:class:`ArmParams` maps the fitted part of the arm file (docs/spec/calibration.md) to an internal
vector ``theta``: ``log kappa, log force_limit, t_glass, log s_rigid, log s_soft, log tau,
log stiffness_scale[0..3N-1], tendon_offset_mm[0..2]`` (logs for the positive quantities, so a
bounded step stays positive and standard errors are relative).

:func:`predict` runs one recording's windows through the model of ``theta`` (each plan episode
solved quasi-statically from the straight arm, window after window, like the arm) and returns the
predicted tip, tensions and achieved displacements at every window and the temperatures at every
temperature sample, with their exact derivatives in ``theta``:

* temperature: the first-order lag behind the recorded setpoint history, closed form between
  setpoint changes, ``d T / d tau`` by the same recursion;
* stiffness: ``curve(T; t_glass, s_rigid, s_soft) * stiffness_scale`` with the warped
  smoothstep's analytic derivatives (:func:`curve_derivatives`);
* equilibrium: :func:`origami_ros.model.sensitivity.equilibrium_jacobian` (implicit function
  theorem on the KKT system) in the stiffnesses, the pulled displacements, ``kappa`` and ``F_l``;
* the motor pulls ``clip(D + offset, 0, d_max)`` and its encoder reads ``min(D, achieved -
  offset)``.

No rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from .arm_file import TRUE_STIFFNESS_RANGE, ArmFile
from .data import Recording

if TYPE_CHECKING:
    from origami_ros.model.params import ModelParams

__all__ = ['ArmParams', 'curve_derivatives', 'temperature_history', 'predict', 'Prediction']

_HEAD = ('model.kappa', 'model.force_limit', 'thermal.t_glass', 'thermal.s_rigid',
         'thermal.s_soft', 'thermal.tau')
_LOG_HEAD = (True, True, False, True, True, True)


@dataclass(frozen=True)
class ArmParams:
    """The fitted parameters of an N-module arm file and their internal coordinates."""

    n_modules: int

    @property
    def names(self) -> list[str]:
        """Parameter names, in the order of ``theta`` (schema keys)."""
        n3 = 3 * self.n_modules
        return (list(_HEAD) + [f'stiffness_scale[{k}]' for k in range(n3)]
                + [f'tendon_offset_mm[{k}]' for k in range(3)])

    @property
    def size(self) -> int:
        """Length of ``theta``."""
        return 6 + 3 * self.n_modules + 3

    @property
    def is_log(self) -> np.ndarray:
        """Which entries of ``theta`` are logarithms of the schema's value."""
        return np.array(list(_LOG_HEAD) + [True] * (3 * self.n_modules) + [False] * 3)

    @property
    def scale_slice(self) -> slice:
        """``theta``'s ``log stiffness_scale`` entries."""
        return slice(6, 6 + 3 * self.n_modules)

    @property
    def offset_slice(self) -> slice:
        """``theta``'s ``tendon_offset_mm`` entries."""
        return slice(6 + 3 * self.n_modules, self.size)

    def values(self, arm: ArmFile) -> np.ndarray:
        """The schema's values of ``arm`` (natural units), in ``theta``'s order."""
        m, th = arm.nominal_model_params(), arm.thermal_params()
        return np.concatenate([[m.kappa, m.force_limit, th.t_glass, th.s_rigid, th.s_soft,
                                th.tau], arm.stiffness_scale, arm.tendon_offset_mm])

    def theta(self, arm: ArmFile) -> np.ndarray:
        """``theta`` of an arm file."""
        v = self.values(arm)
        return np.where(self.is_log, np.log(np.where(self.is_log, v, 1.0)), v)

    def natural(self, theta: np.ndarray) -> np.ndarray:
        """Schema values of ``theta``."""
        theta = np.asarray(theta, dtype=float)
        return np.where(self.is_log, np.exp(np.where(self.is_log, theta, 0.0)), theta)

    def arm(self, theta: np.ndarray, template: ArmFile, name: str | None = None) -> ArmFile:
        """``template`` with the fitted values of ``theta`` (everything else kept)."""
        v = self.natural(theta)
        n3 = 3 * self.n_modules
        model = {**dict(template.model), 'kappa': float(v[0]), 'force_limit': float(v[1])}
        thermal = {**dict(template.thermal), 't_glass': float(v[2]), 's_rigid': float(v[3]),
                   's_soft': float(v[4]), 'tau': float(v[5])}
        return replace(template, name=name or template.name, model=model, thermal=thermal,
                       stiffness_scale=tuple(float(x) for x in v[6:6 + n3]),
                       tendon_offset_mm=tuple(float(x) for x in v[6 + n3:]))

    def bounds(self, arm: ArmFile) -> tuple[np.ndarray, np.ndarray]:
        """Physical bounds of ``theta`` (generous; ``t_glass`` inside ``(t_rigid, t_soft)``)."""
        th = arm.thermal_params()
        n3 = 3 * self.n_modules
        lo = np.concatenate([np.log([0.05, 0.02]), [th.t_rigid + 1.0],
                             np.log([0.5, 0.05, 0.05]), np.full(n3, np.log(0.2)),
                             np.full(3, -15.0)])
        hi = np.concatenate([np.log([5.0, 1.0]), [th.t_soft - 1.0],
                             np.log([12.0, 3.0, 2000.0]), np.full(n3, np.log(5.0)),
                             np.full(3, 15.0)])
        return lo, hi


def curve_derivatives(T: np.ndarray, t_rigid: float, t_glass: float, t_soft: float,
                      s_rigid: float, s_soft: float) -> tuple[np.ndarray, ...]:
    """The thermoplastic curve and its derivatives.

    The curve is :func:`origami_ros.sim.thermal.stiffness_from_temperature`'s.

    Returns:
        ``(s, ds/dT, ds/dt_glass, ds/ds_rigid, ds/ds_soft)``, each shaped like ``T``.
    """
    T = np.asarray(T, dtype=float)
    span = t_soft - t_rigid
    ug = (t_glass - t_rigid) / span
    p = math.log(0.5) / math.log(ug)
    dp_dtg = -math.log(0.5) / (math.log(ug) ** 2) / ug / span
    u_raw = (T - t_rigid) / span
    inside = (u_raw > 0.0) & (u_raw < 1.0)
    u = np.clip(u_raw, 0.0, 1.0)
    uu = np.where(inside, u, 0.5)
    v = np.where(inside, uu ** p, np.where(u >= 1.0, 1.0, 0.0))
    f = v * v * (3.0 - 2.0 * v)
    dfdv = 6.0 * v * (1.0 - v)
    ds = s_rigid - s_soft
    s = s_rigid - ds * f
    dsdT = np.where(inside, -ds * dfdv * p * uu ** (p - 1.0) / span, 0.0)
    dsdtg = np.where(inside, -ds * dfdv * v * np.log(uu) * dp_dtg, 0.0)
    return s, dsdT, dsdtg, 1.0 - f, f


def temperature_history(rec: Recording, tau: float,
                        times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint temperatures at ``times`` from the setpoint history (first-order lag, exact).

    Every joint is at ``rec.ambient`` at the first setpoint change; between changes
    ``T(t) = SP + (T_e - SP) exp(-(t - t_e) / tau)``.

    Returns:
        ``(T (len(times), 3N), dT/dtau (len(times), 3N))``.
    """
    st, sp = rec.setpoint_t, rec.setpoint
    E = len(st)
    Ts = np.empty_like(sp)
    dTs = np.empty_like(sp)
    Ts[0] = rec.ambient
    dTs[0] = 0.0
    for e in range(E - 1):
        dt = st[e + 1] - st[e]
        a = math.exp(-dt / tau)
        Ts[e + 1] = sp[e] + (Ts[e] - sp[e]) * a
        dTs[e + 1] = dTs[e] * a + (Ts[e] - sp[e]) * a * dt / tau ** 2
    times = np.asarray(times, dtype=float)
    idx = np.searchsorted(st, times, side='right') - 1
    before = idx < 0
    idx = np.clip(idx, 0, E - 1)
    dt = np.maximum(times - st[idx], 0.0)[:, None]
    a = np.exp(-dt / tau)
    T = sp[idx] + (Ts[idx] - sp[idx]) * a
    dT = dTs[idx] * a + (Ts[idx] - sp[idx]) * a * dt / tau ** 2
    T[before] = rec.ambient
    dT[before] = 0.0
    return T, dT


@dataclass
class Prediction:
    """What :func:`predict` returns for one recording (``J*``: derivatives in ``theta``)."""

    tip: np.ndarray            # (W, 3) mm
    tension: np.ndarray        # (W, 3)
    displacement: np.ndarray   # (W, 3) mm, motor frame
    temp: np.ndarray           # (K, 3N) at rec.temp_t
    converged: np.ndarray      # (W,) bool
    J_tip: np.ndarray | None = None           # (W, 3, P)
    J_tension: np.ndarray | None = None
    J_displacement: np.ndarray | None = None
    J_temp: np.ndarray | None = None           # (K, 3N): d T / d log tau


def _physics(arm_params: ArmParams, theta: np.ndarray, base_params: ModelParams):
    """A forward model with ``theta``'s kappa and force limit, stiffness range widened."""
    from origami_ros.model import ForwardModel  # noqa: PLC0415 - numba import is slow

    v = arm_params.natural(theta)
    p = replace(base_params, kappa=float(v[0]), force_limit=float(v[1]),
                s_min=min(base_params.s_min, TRUE_STIFFNESS_RANGE[0]),
                s_max=max(base_params.s_max, TRUE_STIFFNESS_RANGE[1]))
    return ForwardModel(n_modules=arm_params.n_modules, params=p)


def _stiffness_jacobian(shape: tuple[int, int, int], derivatives: tuple, scale: np.ndarray,
                        params: tuple, S: np.ndarray, clipped: np.ndarray) -> np.ndarray:
    """dS/dtheta per window, ``shape`` (W, 3N, P), for :func:`predict`.

    ``derivatives``: the curve's ``(ds/dT dT/dtau, ds/dtg, ds/dsr, ds/dss)`` per window and
    joint; ``params``: ``(s_rigid, s_soft, tau)`` (their thetas are logs); ``S`` the scaled
    stiffness, ``clipped`` where it is clipped (no derivative there).
    """
    dsdT_tau, dsdtg, dsdsr, dsdss = derivatives
    sr, ss, tau = params
    dS = np.zeros(shape)
    n3 = shape[1]
    dS[:, :, 2] = dsdtg * scale
    dS[:, :, 3] = dsdsr * scale * sr
    dS[:, :, 4] = dsdss * scale * ss
    dS[:, :, 5] = dsdT_tau * scale * tau
    idx = np.arange(n3)
    dS[:, idx, 6 + idx] = S
    dS[clipped] = 0.0
    return dS


def predict(arm_params: ArmParams, theta: np.ndarray, rec: Recording, template: ArmFile,
            jacobian: bool = True) -> Prediction:
    """Predicted sensor readings of ``rec``'s windows and temperature samples (module docstring).

    Args:
        arm_params: the parameterisation (N).
        theta: internal parameter vector.
        rec: the recording (commands, setpoint history, window times).
        template: the arm file supplying everything not fitted (geometry, t_rigid, t_soft, ...).
        jacobian: also return the derivatives.
    """
    from origami_ros.model.sensitivity import equilibrium_jacobian  # noqa: PLC0415

    n = arm_params.n_modules
    n3 = 3 * n
    P = arm_params.size
    v = arm_params.natural(theta)
    kappa, fl, tg, sr, ss, tau = v[:6]
    scale = v[arm_params.scale_slice]
    off = v[arm_params.offset_slice]
    th = template.thermal_params()
    fm = _physics(arm_params, theta, template.nominal_model_params())
    d_max = fm.params.d_max
    lo_s, hi_s = fm.params.s_min, fm.params.s_max

    Tw, dTw = temperature_history(rec, tau, rec.t)
    s, dsdT, dsdtg, dsdsr, dsdss = curve_derivatives(Tw, th.t_rigid, tg, th.t_soft, sr, ss)
    S = s * scale
    clipped = (S < lo_s) | (S > hi_s)
    S = np.clip(S, lo_s, hi_s)
    W = rec.n_windows
    tip = np.zeros((W, 3))
    tension = np.zeros((W, 3))
    disp = np.zeros((W, 3))
    conv = np.zeros(W, dtype=bool)
    if jacobian:
        Jt = np.zeros((W, 3, P))
        Jf = np.zeros((W, 3, P))
        Jd = np.zeros((W, 3, P))
        dS = _stiffness_jacobian((W, n3, P), (dsdT * dTw, dsdtg, dsdsr, dsdss), scale,
                                 (sr, ss, tau), S, clipped)
    for ep in rec.episodes():
        eq = None
        for w in ep:
            D = rec.command[w]
            Dt_raw = D + off
            Dt = np.clip(Dt_raw, 0.0, d_max)
            eq = fm.solve(Dt, S[w], start=eq)
            conv[w] = bool(eq.converged)
            tip[w] = eq.tip_position
            tension[w] = eq.tendon_tension
            td = np.asarray(eq.tendon_displacement, dtype=float)
            enc = td - off
            use_enc = enc < D - 1e-9
            disp[w] = np.where(use_enc, enc, D)
            if not jacobian:
                continue
            E = equilibrium_jacobian(fm, eq)
            dD = np.zeros((3, P))
            inside = (Dt_raw > 0.0) & (Dt_raw < d_max)
            dD[np.arange(3), arm_params.offset_slice.start + np.arange(3)] = inside
            for key, out in (('tip', Jt), ('tension', Jf), ('displacement', Jd)):
                M = E[key]
                J = M[:, :n3] @ dS[w] + M[:, n3:n3 + 3] @ dD
                J[:, 0] += M[:, n3 + 3] * kappa
                J[:, 1] += M[:, n3 + 4] * fl
                out[w] = J
            # encoder: min(D, achieved - offset)
            for k in range(3):
                if use_enc[k]:
                    Jd[w, k, arm_params.offset_slice.start + k] -= 1.0
                else:
                    Jd[w, k] = 0.0
    temp, dtemp = temperature_history(rec, tau, rec.temp_t)
    pred = Prediction(tip, tension, disp, temp, conv)
    if jacobian:
        pred.J_tip, pred.J_tension, pred.J_displacement = Jt, Jf, Jd
        pred.J_temp = dtemp * tau
    return pred
