"""Fitting an arm file to recordings: bounded nonlinear least squares with exact derivatives.

:func:`fit_arm` minimises, over the parameters of :class:`~origami_ros.calibration.model.
ArmParams` (``kappa``, ``force_limit``, ``t_glass``, ``s_rigid``, ``s_soft``, ``tau``, the 3N
``stiffness_scale`` and the 3 ``tendon_offset_mm``), the weighted residuals of the *fitting*
windows (``scipy.optimize.least_squares``, trust-region reflective, bounded, staged and
restarted, see :func:`fit_arm`, with the Jacobian of :func:`~origami_ros.calibration.model.
predict`):

* tip (3 per window): ``(measured mean - predicted) / (sigma_tip / sqrt(n))``;
* tension (3): the same with ``sigma_rel * |measured| / sqrt(n)`` (plus 2e-4, a slack
  tendon's exact zero);
* achieved displacement (3), encoder: ``sigma`` from the scatter, at least 0.01 mm;
* temperature (3N per temperature sample): ``(measured - lag prediction) / sigma_T``;
* a weak prior towards the start file (``PRIOR_SD``: it only holds what the data cannot);
* the gauge: the common factor of ``stiffness_scale`` against ``s_rigid`` / ``s_soft`` changes
  nothing at all (``curve * scale`` is linear in ``(s_rigid, s_soft)``), so the fit fixes the
  geometric mean of ``stiffness_scale`` to 1 (``s_rigid``, ``s_soft`` carry the batch's level).

The sigmas are the sensors' noise estimated from the within-window scatter (model-free). The
report gives the fitted values with standard errors (from ``(J^T J)^-1`` of the weighted data
Jacobian, gauge fixed, scaled by ``max(1, reduced chi^2)``), ``heldout_rmse_mm`` (RMS of the
held-out windows' mean tip error per coordinate) beside ``noise_floor_mm`` (the RMS of
``sigma_tip / sqrt(n)`` over the same windows: what a perfect model would score), and
``unidentifiable``: the directions of the singular value decomposition of the data Jacobian,
in tolerance units (:data:`TOLERANCE`: 5 % for the positive parameters, 2 °C for ``t_glass``,
0.2 mm for the offsets), whose 3-sigma error exceeds the tolerance (singular value below
:data:`MIN_SINGULAR`). Without tensions the common scale of every stiffness, ``kappa`` and
``force_limit`` is such a direction (the shape does not change when all three scale together).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import least_squares

from .arm_file import ArmFile
from .data import Recording
from .model import ArmParams, predict

if TYPE_CHECKING:
    from .plan import Plan

__all__ = ['fit_arm', 'FitResult', 'UnidentifiableError', 'residuals_and_jacobian',
           'plan_identifiability', 'noise_estimates', 'TOLERANCE', 'MIN_SINGULAR']

#: Tolerance of each parameter kind in theta's units (log: relative; t_glass °C; offsets mm).
TOLERANCE = {'log': 0.05, 'thermal.t_glass': 2.0, 'offset': 0.2}
#: A direction is identified when its 3-sigma error is within the tolerance.
MIN_SINGULAR = 3.0
#: Prior standard deviations (theta units) towards the start file: weak.
PRIOR_SD = {'log': 1.0, 'thermal.t_glass': 15.0, 'offset': 5.0}
GAUGE_WEIGHT = 1e4
FLOORS = {'tip': 1e-3, 'tension_rel': 1e-3, 'temperature': 1e-2, 'displacement': 1e-2}
TENSION_ABS = 2e-4


class UnidentifiableError(RuntimeError):
    """The recordings cannot identify some parameters (the message and ``.result`` say which)."""

    def __init__(self, message: str, result: FitResult | None = None):
        super().__init__(message)
        self.result = result


def _kind_vector(ap: ArmParams, table: dict) -> np.ndarray:
    out = []
    for name, lg in zip(ap.names, ap.is_log):
        if name in table:
            out.append(table[name])
        elif name.startswith('tendon_offset'):
            out.append(table['offset'])
        else:
            out.append(table['log'] if lg else table['offset'])
    return np.asarray(out, float)


def noise_estimates(recs: list[Recording], assumed: dict | None = None) -> dict[str, float]:
    """Per-sample sensor noise from the pooled within-window scatter (floors where none).

    Args:
        recs: recordings.
        assumed: values to use instead (e.g. a plan's assumed noise), by channel.
    """
    out = {}
    for ch, floor in FLOORS.items():
        ss = sum(r.scatter[ch].ss for r in recs)
        dof = sum(r.scatter[ch].dof for r in recs)
        est = float(np.sqrt(ss / dof)) if dof > 0 else 0.0
        if assumed and ch in assumed:
            est = float(assumed[ch])
        out[ch] = max(est, floor)
    return out


@dataclass
class _Problem:
    ap: ArmParams
    recs: list[Recording]
    template: ArmFile
    theta0: np.ndarray
    noise: dict
    use_tension: bool
    use_heldout: bool = False      # residual rows of held-out windows instead of fitting ones
    cache: dict = field(default_factory=dict)


def _rows(prob: _Problem, theta: np.ndarray, jacobian: bool):
    """Data residuals (and Jacobian) of every recording (fitting or held-out windows)."""
    res, jac = [], []
    nz = prob.noise
    nonconv = 0
    for rec in prob.recs:
        pr = predict(prob.ap, theta, rec, prob.template, jacobian=jacobian)
        nonconv += int((~pr.converged).sum())
        sel = rec.heldout if prob.use_heldout else ~rec.heldout
        sq = np.sqrt(rec.n[sel])[:, None]
        se_tip = nz['tip'] / sq
        res.append(((rec.tip[sel] - pr.tip[sel]) / se_tip).ravel())
        if jacobian:
            jac.append((-pr.J_tip[sel] / se_tip[..., None]).reshape(-1, prob.ap.size))
        if prob.use_tension and rec.has_tension:
            se_t = nz['tension_rel'] * np.abs(rec.tension[sel]) / sq + TENSION_ABS
            res.append(((rec.tension[sel] - pr.tension[sel]) / se_t).ravel())
            if jacobian:
                jac.append((-pr.J_tension[sel] / se_t[..., None]).reshape(-1, prob.ap.size))
        se_d = nz['displacement'] / sq
        res.append(((rec.displacement[sel] - pr.displacement[sel]) / se_d).ravel())
        if jacobian:
            jac.append((-pr.J_displacement[sel] / se_d[..., None]).reshape(-1, prob.ap.size))
        if not prob.use_heldout and len(rec.temp_t):
            r_t = (rec.temp - pr.temp) / nz['temperature']
            res.append(r_t.ravel())
            if jacobian:
                Jt = np.zeros((r_t.size, prob.ap.size))
                Jt[:, 5] = (-pr.J_temp / nz['temperature']).ravel()
                jac.append(Jt)
    r = np.concatenate(res)
    return r, (np.vstack(jac) if jacobian else None), nonconv


def _extra_rows(prob: _Problem, theta: np.ndarray):
    """Prior and gauge rows, with their Jacobian."""
    ap = prob.ap
    sd = _kind_vector(ap, PRIOR_SD)
    r_p = (theta - prob.theta0) / sd
    J_p = np.diag(1.0 / sd)
    g = np.zeros(ap.size)
    g[ap.scale_slice] = GAUGE_WEIGHT / (3 * ap.n_modules)
    return np.concatenate([r_p, [g @ theta]]), np.vstack([J_p, g[None]])


def residuals_and_jacobian(prob: _Problem,
                           theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, int]:
    """All residual rows and their Jacobian (data, prior, gauge); cached per theta."""
    key = theta.tobytes()
    if key not in prob.cache:
        r, J, nonconv = _rows(prob, theta, True)
        r2, J2 = _extra_rows(prob, theta)
        prob.cache.clear()
        prob.cache[key] = (np.concatenate([r, r2]), np.vstack([J, J2]), len(r), nonconv)
    return prob.cache[key]


def _gauge_basis(ap: ArmParams) -> np.ndarray:
    """Orthonormal basis of theta's directions that keep the gauge (mean log scale)."""
    g = np.zeros(ap.size)
    g[ap.scale_slice] = 1.0
    g /= np.linalg.norm(g)
    Q, _ = np.linalg.qr(np.column_stack([g, np.eye(ap.size)]))
    return Q[:, 1:ap.size]


def _identifiability(ap: ArmParams, J_data: np.ndarray, threshold: float = MIN_SINGULAR
                     ) -> dict:
    """SVD of the data Jacobian in tolerance units, the gauge removed."""
    tol = _kind_vector(ap, TOLERANCE)
    Q = _gauge_basis(ap)
    A = (J_data * tol[None, :]) @ Q
    _, s, Vt = np.linalg.svd(A, full_matrices=False)
    bad = []
    for sv, vq in zip(s, Vt):
        if sv >= threshold:
            continue
        v = Q @ vq * tol
        v /= np.abs(v).max()
        terms = [(float(c), nm) for c, nm in zip(v, ap.names) if abs(c) >= 0.25]
        terms.sort(key=lambda t: -abs(t[0]))
        label = ' + '.join(f'{c:+.2f} {"log " if ap.is_log[ap.names.index(nm)] else ""}{nm}'
                           for c, nm in terms[:8])
        bad.append({'singular_value': float(sv), 'direction': label})
    return {'singular_values': [float(x) for x in s], 'unidentifiable': bad}


@dataclass
class FitResult:
    """Everything the fit reports (see :meth:`summary`)."""

    arm: ArmFile
    names: list[str]
    values: np.ndarray
    stderr: np.ndarray
    start: np.ndarray
    heldout_rmse_mm: float | None
    noise_floor_mm: float | None
    fit_rmse_mm: float
    fit_noise_floor_mm: float
    noise: dict
    identifiability: dict
    seconds: float
    nfev: int
    n_windows_fit: int
    n_windows_heldout: int
    nonconverged: int
    success: bool
    message: str
    residuals: dict = field(default_factory=dict)

    @property
    def unidentifiable(self) -> list[dict]:
        """Directions the data could not fix (beyond the gauge)."""
        return self.identifiability['unidentifiable']

    def summary(self) -> dict:
        """JSON-ready report."""
        return {
            'ok': self.success and not self.unidentifiable,
            'arm': self.arm.name,
            'fitted': {k: float(v) for k, v in zip(self.names, self.values)},
            'stderr': {k: float(v) for k, v in zip(self.names, self.stderr)},
            'start': {k: float(v) for k, v in zip(self.names, self.start)},
            'heldout_rmse_mm': self.heldout_rmse_mm,
            'noise_floor_mm': self.noise_floor_mm,
            'fit_rmse_mm': self.fit_rmse_mm,
            'fit_noise_floor_mm': self.fit_noise_floor_mm,
            'noise_per_sample': self.noise,
            'unidentifiable': self.unidentifiable,
            'gauge': 'geometric mean of stiffness_scale = 1 (a common factor of stiffness_scale '
                     'against thermal.s_rigid and s_soft changes nothing)',
            'singular_values': self.identifiability['singular_values'],
            'n_windows_fit': self.n_windows_fit,
            'n_windows_heldout': self.n_windows_heldout,
            'nonconverged_solves': self.nonconverged,
            'nfev': self.nfev,
            'seconds': round(self.seconds, 2),
            'message': self.message,
        }


def _tip_rms(recs: list[Recording], preds: list, which: str, noise_tip: float):
    err, floor = [], []
    for rec, pr in zip(recs, preds):
        sel = rec.heldout if which == 'heldout' else ~rec.heldout
        if not sel.any():
            continue
        err.append((rec.tip[sel] - pr.tip[sel]).ravel())
        floor.append(np.repeat(noise_tip ** 2 / rec.n[sel], 3))
    if not err:
        return None, None
    e = np.concatenate(err)
    return float(np.sqrt(np.mean(e ** 2))), float(np.sqrt(np.mean(np.concatenate(floor))))


def _check(recs: list[Recording], start: ArmFile) -> None:
    if not recs:
        raise ValueError('no recordings to fit')
    for r in recs:
        if r.n_modules != start.n_modules:
            raise ValueError(f'recording {r.name} is of a {r.n_modules}-module arm, the start '
                             f'arm file {start.name!r} has {start.n_modules} modules')
    if not any((~r.heldout).any() for r in recs):
        raise ValueError('the recordings have no fitting windows (every episode is held out)')


def _least_squares(prob: _Problem, theta0: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   max_nfev: int) -> tuple[Any, int]:
    """The staged least squares of :func:`fit_arm`: its solution and evaluations."""
    def fun(th: np.ndarray) -> np.ndarray:
        return residuals_and_jacobian(prob, th)[0]

    def jac(th: np.ndarray) -> np.ndarray:
        return residuals_and_jacobian(prob, th)[1]

    # theta is already well scaled (logs, degC, mm): x_scale='jac' was seen to stop early on
    # the kinks of the active set (stall onsets); a second run from the solution polishes
    opts = dict(jac=jac, bounds=(lo, hi), method='trf', x_scale=1.0, xtol=1e-10, ftol=1e-10,
                gtol=1e-10)
    # restarts: the residuals have kinks where the active set changes (a stall's onset, a
    # tendon going slack), where the trust region can shrink to nothing; a fresh start from the
    # best point resets it. Stop when a run improves the cost by less than 1e-5 (relative).
    # stage 1: the windows with every joint on a plateau (cold or hot: the curve's transition,
    # t_glass and s_rigid, plays no part there), which fixes the joints, kappa, F_l and the
    # offsets without the transition's local minima; stage 2: everything from there
    nfev = 0
    x_start = theta0
    plateau = _plateau_problem(prob, theta0)
    if plateau is not None:
        def fun1(th: np.ndarray) -> np.ndarray:
            return residuals_and_jacobian(plateau, th)[0]

        def jac1(th: np.ndarray) -> np.ndarray:
            return residuals_and_jacobian(plateau, th)[1]

        s1 = least_squares(fun1, theta0, max_nfev=max(3, max_nfev // 3),
                           **{**opts, 'jac': jac1})
        nfev += int(s1.nfev)
        x_start = s1.x
    sol = least_squares(fun, x_start, max_nfev=max(3, max_nfev // 3), **opts)
    nfev += int(sol.nfev)
    # the curve's transition (t_glass, s_rigid) has local minima (a stall's onset moves with
    # it): scan a grid around the first solution on the windows on the transition, restart there
    scan = _scan_transition(prob, sol.x, lo, hi)
    if scan is not None:
        alt = least_squares(fun, scan, max_nfev=max(3, max_nfev // 3), **opts)
        nfev += int(alt.nfev)
        if alt.cost < sol.cost:
            sol = alt
    while nfev < max_nfev:
        again = least_squares(fun, sol.x, max_nfev=max(3, min(max_nfev - nfev,
                                                                  max_nfev // 3)), **opts)
        nfev += int(again.nfev)
        better = again.cost < sol.cost * (1.0 - 1e-5)
        if again.cost < sol.cost:
            sol = again
        if not better:
            break
    return sol, nfev


def _standard_errors(ap: ArmParams, J_data: np.ndarray, r: np.ndarray, n_data: int,
                     values: np.ndarray) -> np.ndarray:
    """Standard errors of the fitted ``values``: the covariance with the gauge fixed."""
    Q = _gauge_basis(ap)
    A = J_data @ Q
    dof = max(1, n_data - (ap.size - 1))
    chi2 = float(np.sum(r[:n_data] ** 2)) / dof
    cov_q = np.linalg.pinv(A.T @ A) * max(1.0, chi2)
    cov = Q @ cov_q @ Q.T
    se_theta = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return np.where(ap.is_log, values * se_theta, se_theta)


def fit_arm(recs: list[Recording], start: ArmFile, use_tension: bool = True,
            allow_unidentifiable: bool = False, max_nfev: int = 60,
            name: str | None = None) -> FitResult:
    """Fit ``start`` to the recordings (module docstring).

    Args:
        recs: the recordings (windows marked fitting / held out).
        start: the start arm file (usually the nominal); what is not fitted is kept from it.
        use_tension: fit the tensions too (False: the shape only; the common scale is then
            unidentifiable).
        allow_unidentifiable: return a result even when some direction is unidentifiable
            (held at the start by the prior); otherwise :class:`UnidentifiableError`.
        max_nfev: most evaluations of the least squares.
        name: the fitted arm's name.

    Raises:
        ValueError: no recordings, mismatched modules, no fitting windows, or the model not
            converging on the recordings.
        UnidentifiableError: see ``allow_unidentifiable``.
    """
    _check(recs, start)
    t0 = time.perf_counter()
    ap = ArmParams(start.n_modules)
    theta0 = ap.theta(start)
    lo, hi = ap.bounds(start)
    theta0 = np.clip(theta0, lo + 1e-9, hi - 1e-9)
    noise = noise_estimates(recs)
    prob = _Problem(ap, recs, start, theta0, noise, use_tension)

    # fail early (one evaluation, reused by the least squares) on data that cannot identify
    # some direction even at the start; the final check at the solution uses MIN_SINGULAR
    _, J0, n0, _ = residuals_and_jacobian(prob, theta0)
    early = _identifiability(ap, J0[:n0], threshold=MIN_SINGULAR / 3.0)
    if early['unidentifiable'] and not allow_unidentifiable:
        raise UnidentifiableError(_unidentifiable_message(early['unidentifiable']))
    sol, nfev = _least_squares(prob, theta0, lo, hi, max_nfev)
    r, J, n_data, nonconv = residuals_and_jacobian(prob, sol.x)
    total_windows = sum(int((~x.heldout).sum()) for x in recs)
    if nonconv > 0.05 * sum(x.n_windows for x in recs):
        raise ValueError(f'the model did not converge on {nonconv} of the windows at the fit: '
                         f'the recording does not look like this arm (wrong plan or arm file?)')
    J_data = J[:n_data]
    ident = _identifiability(ap, J_data)
    values = ap.natural(sol.x)
    se = _standard_errors(ap, J_data, r, n_data, values)
    preds = [predict(ap, sol.x, rec, start, jacobian=False) for rec in recs]
    h_rmse, h_floor = _tip_rms(recs, preds, 'heldout', noise['tip'])
    f_rmse, f_floor = _tip_rms(recs, preds, 'fit', noise['tip'])
    arm = ap.arm(sol.x, start, name=name or f'{start.name}-fitted')
    res = FitResult(arm=arm, names=ap.names, values=values, stderr=se,
                    start=ap.natural(theta0), heldout_rmse_mm=h_rmse, noise_floor_mm=h_floor,
                    fit_rmse_mm=f_rmse, fit_noise_floor_mm=f_floor, noise=noise,
                    identifiability=ident, seconds=time.perf_counter() - t0, nfev=nfev,
                    n_windows_fit=total_windows,
                    n_windows_heldout=sum(int(x.heldout.sum()) for x in recs),
                    nonconverged=nonconv, success=bool(sol.status > 0), message=str(sol.message),
                    residuals={'recs': recs, 'preds': preds})
    if ident['unidentifiable'] and not allow_unidentifiable:
        raise UnidentifiableError(_unidentifiable_message(ident['unidentifiable']), res)
    return res


def _plateau_problem(prob: _Problem, theta: np.ndarray) -> _Problem | None:
    """``prob`` on the fitting windows whose joints are all on a plateau (None: too few)."""
    from .model import temperature_history  # noqa: PLC0415

    th = prob.template.thermal_params()
    tau = prob.ap.natural(theta)[5]
    subs = []
    for rec in prob.recs:
        T, _ = temperature_history(rec, tau, rec.t)
        flat = ~((T > th.t_rigid + 0.5) & (T < th.t_soft - 0.5)).any(axis=1) | rec.heldout
        subs.append(rec.subset(flat))
    if sum(int((~r.heldout).sum()) for r in subs) < 20 or \
            all(r.n_windows == x.n_windows for r, x in zip(subs, prob.recs)):
        return None
    return _Problem(prob.ap, subs, prob.template, prob.theta0, prob.noise, prob.use_tension)


def _scan_transition(prob: _Problem, theta: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """Best ``(t_glass, s_rigid)`` of a grid around ``theta`` on the transition's windows.

    Returns the new start (None when no window is on the transition or theta is the best).
    """
    from .model import temperature_history  # noqa: PLC0415

    th = prob.template.thermal_params()
    tau = prob.ap.natural(theta)[5]
    subs = []
    for rec in prob.recs:
        T, _ = temperature_history(rec, tau, rec.t)
        on = ((T > th.t_rigid + 2.0) & (T < th.t_soft - 2.0)).any(axis=1) & ~rec.heldout
        if on.sum() >= 5:
            subs.append(rec.subset(on))
    if not subs:
        return None
    sub = _Problem(prob.ap, subs, prob.template, prob.theta0, prob.noise, prob.use_tension)
    best, best_cost = None, float(np.sum(_rows(sub, theta, False)[0] ** 2))
    for dtg in (-4.5, -3.0, -1.5, 0.0, 1.5, 3.0, 4.5):
        for dsr in (np.log(0.8), 0.0, np.log(1.25)):
            if dtg == 0.0 and dsr == 0.0:
                continue
            x = theta.copy()
            x[2] += dtg
            x[3] += dsr
            x = np.clip(x, lo + 1e-9, hi - 1e-9)
            c = float(np.sum(_rows(sub, x, False)[0] ** 2))
            if c < best_cost:
                best, best_cost = x, c
    return best


def _unidentifiable_message(bad: list[dict]) -> str:
    dirs = '; '.join(f"{d['direction']} (singular value {d['singular_value']:.3g})"
                     for d in bad)
    return (f'the recordings cannot identify {len(bad)} parameter combination(s) to within '
            f'tolerance (3 sigma): {dirs}. Record the plan of origami-calibrate plan (with '
            f'tensions), or pass --allow-unidentifiable to hold them at the start file')


def plan_identifiability(plan: Plan, arm: ArmFile, noise: dict,
                         use_tension: bool = True) -> dict:
    """The proof a plan identifies the arm file: the data Jacobian's SVD on the noise-free plan.

    The plan is run offline on ``arm`` (exact sensors) and the fit's weighted Jacobian is taken
    there with the assumed per-sample ``noise`` (``tip``, ``tension_rel``, ``temperature``,
    ``displacement``), in tolerance units, gauge removed (:data:`MIN_SINGULAR`).
    """
    from dataclasses import replace  # noqa: PLC0415

    from .arm_file import SensorNoise  # noqa: PLC0415
    from .synthetic import simulate_recording  # noqa: PLC0415

    exact = replace(arm, sensors=SensorNoise())
    rec = simulate_recording(plan, exact, seed=0)
    rec.heldout[:] = np.array([plan.episodes[e].heldout for e in rec.episode])
    ap = ArmParams(arm.n_modules)
    nz = noise_estimates([rec], assumed=noise)
    prob = _Problem(ap, [rec], arm, ap.theta(arm), nz, use_tension)
    _, J, n_data, _ = residuals_and_jacobian(prob, ap.theta(arm))
    out = _identifiability(ap, J[:n_data])
    out['assumed_noise'] = {k: float(v) for k, v in nz.items()}
    out['tensions'] = bool(use_tension)
    out['tolerance'] = ('singular values in tolerance units (5 % positive parameters, 2 degC '
                        f't_glass, 0.2 mm offsets); identified: >= {MIN_SINGULAR:g}')
    return out
