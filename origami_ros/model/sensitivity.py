"""Sensitivity of the equilibrium tip to the tendon displacements and the stiffnesses.

:func:`tip_jacobian` differentiates through the equilibrium (implicit function theorem on the
KKT system at the solver's active set). At an equilibrium the free chords ``f`` (those not on
a bound) and the taut tendons ``t`` satisfy

    g_f(b; S) + A_tf^T T_t + F_l A_sf^T 1 = 0,      A_tf b = N b_ini - d_t,

(``g`` the energy gradient, ``A`` the face incidence, stalled tendons ``s`` pulling with
``F_l``, slack ones with 0; pinned chords stay on their bounds). Differentiating, with ``H_ff``
the exact energy Hessian (block-diagonal per module; the kernels' forward-mode joint Hessian
plus the VSJ term),

    [H_ff  A_tf^T] [db_f]   [-dg_f/dS dS]
    [A_tf    0   ] [dT_t] = [  -dd_t    ],        dg_jk/ds_jk = 1/2 d(gamma^2)/db (b_jk).

The tip's dependence on the chords, ``d tip / d b`` (3 x 3N), comes from central differences of
the kernels' forward kinematics (smooth, no equilibrium solve; step 1e-6 mm, error ~1e-8).
The chain ``d tip/d b @ d b/d(S, D)`` is the Jacobian. It holds while the active set does not
change (a stalled tendon's displacement has no effect; a pinned chord does not move).

:func:`tip_jacobian_fd` differentiates by finite differences of warm-started solves (each
perturbed equilibrium is solved from the unperturbed one, so it stays on the same branch);
it is the reference the implicit version is tested against.
"""
from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt
from numba import njit

from .energy import arm_hessian, gamma_sq_derivs, module_joint_terms
from .forward import Equilibrium, ForwardModel
from .kinematics import poses_many
from .layout import FASTMATH
from .solver import STALL, TAUT

FK_STEP = 1e-6   # mm, central-difference step of d tip / d b


@njit(cache=True, fastmath=FASTMATH)
def _dgds(b: np.ndarray, b_ini: float, out: np.ndarray):
    """Derivative d g_jk / d s_jk = 1/2 d(gamma^2)/db of every chord's gradient, (N, 3)."""
    for j in range(b.shape[0]):
        for k in range(3):
            _, d1, _ = gamma_sq_derivs(b[j, k], b_ini)
            out[j, k] = 0.5 * d1


def chord_gradient(model: ForwardModel, chords: npt.ArrayLike, psi: npt.ArrayLike,
                   stiffness: npt.ArrayLike) -> np.ndarray | None:
    """The energy gradient ``g = dE / d chords`` at given chords, (N, 3) (None: the FK fails).

    The spherical-joint term (exact, :func:`~origami_ros.model.energy.module_joint_terms`) plus
    the VSJ term ``1/2 s_jk d(gamma^2)/db``; at an equilibrium every free chord of face ``k``
    has ``g_jk + T_k = 0``.

    Args:
        model: the forward model.
        chords: (N, 3) chords, mm.
        psi: (N, 3) FK circle angles near the shape (an equilibrium's), start of the FK.
        stiffness: (3N,) VSJ stiffness.
    """
    tabs, chir, prm = model.arm
    n = model.n
    b = np.ascontiguousarray(chords, dtype=np.float64).reshape(n, 3)
    ps = np.ascontiguousarray(psi, dtype=np.float64).reshape(n, 3)
    s = np.asarray(stiffness, dtype=np.float64).reshape(n, 3)
    g = np.zeros((n, 3))
    for j in range(n):
        ok, _, _, grad, _, _ = module_joint_terms(b[j].copy(), ps[j].copy(), tabs, chir[j], prm)
        if not ok:
            return None
        g[j] = grad
    dg = np.zeros((n, 3))
    _dgds(b, model.params.b_ini, dg)
    return g + s * dg


def tip_chord_jacobian(model: ForwardModel, eq: Equilibrium) -> np.ndarray:
    """D tip / d chords at one equilibrium: (3, 3N) mm/mm (central differences of the FK)."""
    n = model.n
    b0 = np.asarray(eq.chords, dtype=np.float64).reshape(n * 3)
    B = np.repeat(b0[None], 2 * 3 * n, axis=0)
    idx = np.arange(3 * n)
    B[idx, idx] += FK_STEP
    B[3 * n + idx, idx] -= FK_STEP
    psi = np.repeat(np.asarray(eq.psi, dtype=np.float64)[None], 2 * 3 * n, axis=0)
    plates = np.zeros((6 * n, n + 1, 4, 4))
    tip = np.zeros((6 * n, 4, 4))
    prev = numba.get_num_threads()   # a small batch: waking numba's workers costs more than it
    numba.set_num_threads(1)
    try:
        poses_many(np.ascontiguousarray(B.reshape(6 * n, n, 3)), psi, model.arm, plates, tip)
    finally:
        numba.set_num_threads(prev)
    t = tip[:, :3, 3]
    return ((t[:3 * n] - t[3 * n:]) / (2.0 * FK_STEP)).T


def _kkt_sensitivity(model: ForwardModel, eq: Equilibrium):
    """Implicit derivatives of the chords and taut tensions in (S, D, kappa, F_l).

    Returns ``(db (3N, P), dT_taut (3, P), taut list)`` with ``P = 3N + 5`` columns ordered
    ``s_1..s_3N, d_1..d_3, kappa, F_l`` (module docstring; ``d g / d kappa`` is the spherical
    joints' gradient over kappa, ``-(T_face + s dgamma^2/db / 2) / kappa`` at a free chord by
    stationarity; a stalled tendon pulls its free chords with ``F_l``).
    """
    if eq.batched:
        raise ValueError('the sensitivity takes a single equilibrium; index the batch')
    p = model.params
    n = model.n
    b = np.ascontiguousarray(np.asarray(eq.chords, dtype=np.float64))
    s = np.ascontiguousarray(np.asarray(eq.stiffness, dtype=np.float64).reshape(n, 3))
    H = np.zeros((n, 3, 3))
    if not arm_hessian(b, np.ascontiguousarray(eq.psi, dtype=np.float64), s, model.arm, H):
        raise ValueError('forward kinematics failed at this equilibrium')
    dg = np.zeros((n, 3))
    _dgds(b, p.b_ini, dg)
    tol = 1e-9 * p.b_ini
    free = ((b > p.b_min + tol) & (b < p.b_ini - tol)).reshape(-1)       # (3N,) module-major
    Hf = np.zeros((3 * n, 3 * n))
    for j in range(n):
        Hf[3 * j:3 * j + 3, 3 * j:3 * j + 3] = H[j]
    fi = np.where(free)[0]
    mode = np.asarray(eq.mode)
    taut = [k for k in range(3) if mode[k] == TAUT and np.any(free[k::3])]
    nf, nt = len(fi), len(taut)
    ncol = 3 * n + 5
    M = np.zeros((nf + nt, nf + nt))
    M[:nf, :nf] = Hf[np.ix_(fi, fi)]
    for r, k in enumerate(taut):
        col = (fi % 3 == k).astype(float)
        M[:nf, nf + r] = col
        M[nf + r, :nf] = col
    rhs = np.zeros((nf + nt, ncol))
    rhs[np.arange(nf), fi] = -dg.reshape(-1)[fi]                          # d/ds of g_f
    for r, k in enumerate(taut):
        rhs[nf + r, 3 * n + k] = -1.0                                     # d/dd_k of the row
    tension = np.asarray(eq.tendon_tension, dtype=np.float64)
    face = fi % 3
    g_vsj = (s.reshape(-1) * dg.reshape(-1))[fi]
    rhs[:nf, 3 * n + 3] = (tension[face] + g_vsj) / p.kappa              # d/dkappa of g_f
    rhs[:nf, 3 * n + 4] = -(mode[face] == STALL).astype(float)           # d/dF_l of F_l A_s^T 1
    sol = np.linalg.lstsq(M, rhs, rcond=None)[0] if nf + nt else np.zeros((0, ncol))
    db = np.zeros((3 * n, ncol))
    db[fi] = sol[:nf]
    dT = np.zeros((3, ncol))
    for r, k in enumerate(taut):
        dT[k] = sol[nf + r]
    return db, dT, taut


def tip_jacobian(model: ForwardModel, eq: Equilibrium) -> np.ndarray:
    """Exact d tip / d (S, D) at one equilibrium by implicit differentiation (module docstring).

    Args:
        model: the forward model the equilibrium was solved with.
        eq: a single (unbatched) converged equilibrium.

    Returns:
        (3, 3N + 3): d tip (mm) / d (s_1..s_3N, d_1..d_3).

    Raises:
        ValueError: ``eq`` is batched, or the Hessian cannot be evaluated there.
    """
    if eq.batched:
        raise ValueError('tip_jacobian takes a single equilibrium; index the batch')
    db, _, _ = _kkt_sensitivity(model, eq)
    return tip_chord_jacobian(model, eq) @ db[:, :3 * model.n + 3]


def equilibrium_jacobian(model: ForwardModel, eq: Equilibrium) -> dict[str, np.ndarray]:
    """Exact derivatives of what a sensor sees at one equilibrium, for calibration.

    Columns (``P = 3N + 5``): the stiffnesses ``s_1..s_3N``, the displacements the motors pull
    ``d_1..d_3``, ``kappa`` and the force limit ``F_l``. Rows: ``tip`` (3, mm), ``tension``
    (3, model units per mm: a taut tendon's multiplier, a stalled one's ``F_l``, a slack one's
    0) and ``displacement`` (3, mm: what the motor achieved, ``d`` unless stalled, then the
    face shortening ``N b_ini - sum_j b_k^j``). Valid while the active set does not change,
    like :func:`tip_jacobian` (same implicit system, two more right-hand sides).

    Args:
        model: the forward model the equilibrium was solved with (its ``kappa`` and ``F_l``).
        eq: a single (unbatched) converged equilibrium.

    Returns:
        ``{'tip': (3, P), 'tension': (3, P), 'displacement': (3, P)}``.
    """
    n = model.n
    db, dT, _ = _kkt_sensitivity(model, eq)
    mode = np.asarray(eq.mode)
    tip = tip_chord_jacobian(model, eq) @ db
    for k in range(3):
        if mode[k] == STALL:
            dT[k] = 0.0
            dT[k, 3 * n + 4] = 1.0
    disp = np.zeros((3, 3 * n + 5))
    D = np.asarray(eq.command, dtype=np.float64)
    short = np.asarray(eq.tendon_displacement, dtype=np.float64) < D - 1e-9
    for k in range(3):
        if mode[k] == STALL or short[k]:
            disp[k] = -db[k::3].sum(axis=0)
        else:
            disp[k, 3 * n + k] = 1.0
    return {'tip': tip, 'tension': dT, 'displacement': disp}


def _repeat(eq: Equilibrium, reps: int) -> Equilibrium:
    """Each equilibrium of the batch ``eq`` repeated ``reps`` times (batch B * reps)."""
    return Equilibrium(**{k: np.repeat(np.asarray(v), reps, axis=0)
                          for k, v in eq.__dict__.items()})


def tip_jacobian_fd(model: ForwardModel, eq: Equilibrium, h_d: float = 1e-3, h_s: float = 1e-4
                    ) -> np.ndarray:
    """Central-difference Jacobian of the tip w.r.t. (S, D) at a batch of equilibria.

    Args:
        model: the forward model.
        eq: batched equilibria (batch B); their ``command`` and ``stiffness`` are the point.
        h_d: displacement step, mm.
        h_s: stiffness step (model units).

    Returns:
        (B, 3, 3N + 3): d tip (mm) / d (S_1..S_3N, d_1..d_3); one-sided where a bound is hit.
    """
    p = model.params
    S0 = np.asarray(eq.stiffness)
    D0 = np.asarray(eq.command)
    B, nS = S0.shape
    nz = nS + 3
    z0 = np.concatenate([S0, D0], axis=1)
    lo = np.concatenate([np.full(nS, p.s_min), np.zeros(3)])
    hi = np.concatenate([np.full(nS, p.s_max), np.full(3, p.d_max)])
    h = np.concatenate([np.full(nS, h_s), np.full(3, h_d)])
    zp = np.repeat(z0[:, None, :], nz, axis=1)
    zm = zp.copy()
    idx = np.arange(nz)
    zp[:, idx, idx] = np.minimum(z0 + h, hi)
    zm[:, idx, idx] = np.maximum(z0 - h, lo)
    Z = np.concatenate([zp, zm], axis=1).reshape(B * 2 * nz, nz)
    sol = model.solve_batch(Z[:, nS:], Z[:, :nS], start=_repeat(eq, 2 * nz))
    tip = sol.tip_position.reshape(B, 2, nz, 3)
    dz = (zp[:, idx, idx] - zm[:, idx, idx])           # (B, nz)
    return np.swapaxes((tip[:, 0] - tip[:, 1]) / dz[..., None], 1, 2)
