"""Potential energy of the arm and its derivatives in the chords (numba kernels).

Every energy term lives in a module's own frames, so the energy is separable:
``E = sum_j [ 1/2 sum_k s_k gamma(b_k)^2 + g_c(b^j) ]`` where ``g_c`` (the spherical-joint
term, chirality ``c``) depends on the module's three chords only.

- The VSJ term is analytic (:func:`gamma_sq_derivs`, finite at the straight link).
- ``g_c``'s gradient is analytic too (:func:`joint_eval`): the FK sensitivity
  ``d psi / d b = -F_psi^-1 F_b`` (:func:`~origami_ros.model.kinematics.fk_sensitivity`), the
  top plate's variations are rigid twists, and ``d(theta^2/2)/dn`` of every joint angle is
  ``-(theta / sin theta)`` times the perpendicular part of the rest direction (finite at
  theta = 0).
- Its Hessian is exact (:func:`~origami_ros.model.hessian.joint_hessian`, its own module):
  forward-mode differentiation of the gradient formula along the three chord directions, at
  the cost of about one more gradient evaluation and no extra FK solve.

Both are tested against finite differences of the energy (``test/unit/test_model_kernels.py``) and
the energy against a plain numpy evaluation of the spec's joint angles. Rows of the work arrays
and columns of ``lin`` are named in :mod:`origami_ros.model.layout` (``ly`` here).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import layout as ly
from .hessian import joint_hessian
from .joint_geometry import angle, cross_dot, link_geometry, theta_over_sin
from .kinematics import fk_sensitivity, fk_solve, one_module, top_frame

__all__ = ['arm_energy', 'arm_hessian', 'gamma_sq_derivs', 'joint_eval', 'joint_hessian',
           'module_joint_terms']


# ---------------------------------------------------------------------------------------------
# VSJ fold term (analytic)
# ---------------------------------------------------------------------------------------------


@njit(cache=True, fastmath=ly.FASTMATH)
def gamma_sq_derivs(b: float, b_ini: float) -> tuple[float, float, float]:
    """``gamma^2`` with ``b = b_ini cos(gamma/2)`` and its first two derivatives in ``b``.

    Written with ``theta = arccos(b / b_ini) = gamma / 2`` so that value and derivatives stay
    finite at the straight link (``b = b_ini``), where ``gamma^2 ~ 8 (1 - b / b_ini)``.

    Args:
        b: chord, mm (clipped to ``[-b_ini, b_ini]``).
        b_ini: straight chord, mm.

    Returns:
        ``(gamma^2, d gamma^2 / db, d2 gamma^2 / db2)`` in rad^2, rad^2/mm, rad^2/mm^2.
    """
    x = b / b_ini
    if x > 1.0:
        x = 1.0
    if x < -1.0:
        x = -1.0
    t = 1.0 - x
    if t < 1e-6:
        # series in t of arccos(1-t)^2 = 2t + t^2/3 + 8t^3/45
        th2 = 2 * t + t * t / 3.0
        d1 = -(2.0 + 2.0 * t / 3.0)          # d(theta^2)/dx
        d2 = 2.0 / 3.0 + 16.0 * t / 15.0     # d2(theta^2)/dx2
    else:
        th = math.acos(x)
        sn = math.sin(th)
        th2 = th * th
        d1 = -2.0 * th / sn
        d2 = (2.0 / (sn * sn)) * (1.0 - th * x / sn)
    return 4.0 * th2, 4.0 * d1 / b_ini, 4.0 * d2 / (b_ini * b_ini)



@njit(cache=True, fastmath=ly.FASTMATH, inline='always')
def joint_eval(b: np.ndarray, psi: np.ndarray, psr: np.ndarray, jm: int, tabs: np.ndarray, c: int,
               prm: np.ndarray, grad: bool, lin: np.ndarray, W: np.ndarray) -> tuple[bool, float]:
    """FK, spherical-joint energy and (``grad``) its analytic gradient of module row ``jm``.

    Gradient: the top joint point ``Q_k`` depends on its own chord ``beta_k`` and angle
    ``psi_k``; the FK residuals give ``d psi / d beta = -F_psi^-1 F_beta``. Any such variation
    moves the top plate rigidly, so the top frame turns by the twist
    ``w = (2 / (3 r^2)) (I - z z^T / 2) sum_k r_k x dQ_k`` (``r_k = Q_k - o``, equilateral
    triangle of circumradius ``r = l / sqrt 3``), and an upper-end rest direction ``c = R c_top``
    moves by ``w x c``. For a unit direction ``y`` and link vector ``n``,
    ``d(theta^2 / 2) / dn = -(theta / sin theta) (y - (y.n^) n^) / |n|``. Collecting the link
    terms per top point (``Gam_k``) and the frame term as a torque ``tau = sum c x d/dc`` gives
    the force ``f_k = Gam_k + (M^-1 tau) x r_k`` on ``Q_k`` and
    ``dg/dbeta_j = kappa (f_j . dQ_j/dbeta_j + sum_k (f_k . dQ_k/dpsi_k) dpsi_k/dbeta_j)``.

    Args:
        b: (N, 3) chords, mm.
        psi: (N, 3) FK angles; row ``jm`` is the warm start (or tangent prediction) and receives
            the FK solution.
        psr: (N, 3) reference angles of the branch-jump guard (see
            :func:`~origami_ros.model.kinematics.fk_solve`).
        jm: module row.
        tabs: (2, TAB_LEN) chirality tables.
        c: chirality row of the module.
        prm: parameter vector.
        grad: whether to compute the gradient.
        lin: (N, L_LEN); with ``grad`` row ``jm`` receives the gradient (``L_G``), the FK
            sensitivity in face order (``L_DP``, for tangent predictions) and the joint angles
            (``L_TH``, for :func:`joint_hessian` at the same point).
        W: (W_ROWS, 3) work array.

    Returns:
        ``(ok, energy)``: ok False when the FK fails.
    """
    if not fk_solve(b, psi, psr, jm, tabs, c, prm, W):
        return False, 0.0
    top_frame(W)
    a = prm[ly.P_A]
    l = prm[ly.P_L]
    kappa = prm[ly.P_KAPPA]
    if grad:
        for k in range(3):
            for i in range(3):
                W[ly.W_F + k, i] = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    acc = 0.0
    for m in range(6):
        hi, nn, u0, u1, u2, y0, y1, y2, c0, c1, c2 = link_geometry(W, tabs, c, m)
        # lower end: angle to the rest direction in the bottom frame
        _, _, _, sn1, cs1 = cross_dot(u0, u1, u2, y0, y1, y2)
        th1 = angle(sn1, cs1)
        # upper end: angle to the rest direction carried by the top frame, c = R c_top
        ex, ey, ez, sn2, cs2 = cross_dot(u0, u1, u2, c0, c1, c2)
        th2 = angle(sn2, cs2)
        acc += th1 * th1 + th2 * th2
        if grad:
            lin[jm, ly.L_TH + 2 * m] = th1
            lin[jm, ly.L_TH + 2 * m + 1] = th2
            f1 = theta_over_sin(sn1, th1) / nn
            f2 = theta_over_sin(sn2, th2)
            g2 = f2 / nn
            W[ly.W_F + hi, 0] -= f1 * (y0 - cs1 * u0) + g2 * (c0 - cs2 * u0)
            W[ly.W_F + hi, 1] -= f1 * (y1 - cs1 * u1) + g2 * (c1 - cs2 * u1)
            W[ly.W_F + hi, 2] -= f1 * (y2 - cs1 * u2) + g2 * (c2 - cs2 * u2)
            # c x d(theta2^2/2)/dc = -f2 c x u^  (= +f2 u^ x c)
            tx += f2 * ex
            ty += f2 * ey
            tz += f2 * ez
    energy = 0.5 * kappa * acc
    if not grad:
        return True, energy
    # twist of the top frame: w = M^-1 sum r_k x dQ_k, M^-1 = (2 / (3 r^2)) (I - z z^T / 2)
    zx = W[ly.W_R + 0, 2]
    zy = W[ly.W_R + 1, 2]
    zz = W[ly.W_R + 2, 2]
    sc = 2.0 / (l * l)            # 2 / (3 r^2) with r^2 = l^2 / 3
    tdz = 0.5 * (tx * zx + ty * zy + tz * zz)
    tx = sc * (tx - tdz * zx)
    ty = sc * (ty - tdz * zy)
    tz = sc * (tz - tdz * zz)
    ll = l * l
    # forces f_k = Gam_k + tau' x r_k (in W_F); chord sensitivities C_k; the forces along the
    # circles (phi_k) and along the chords at fixed psi
    for k in range(3):
        rx = W[ly.W_Q + k, 0] - W[ly.W_O, 0]
        ry = W[ly.W_Q + k, 1] - W[ly.W_O, 1]
        rz = W[ly.W_Q + k, 2] - W[ly.W_O, 2]
        W[ly.W_F + k, 0] += ty * rz - tz * ry
        W[ly.W_F + k, 1] += tz * rx - tx * rz
        W[ly.W_F + k, 2] += tx * ry - ty * rx
        beta = b[jm, int(tabs[c, ly.T_CHORD + k])]
        s = (a * a - beta * beta + ll) / (2.0 * l)
        rho = math.sqrt(a * a - s * s)
        ds = -beta / l
        drr = -s * ds / (rho * rho)          # (d rho / d beta) / rho
        pc = 0.0
        pq = 0.0
        for i in range(3):
            ek = tabs[c, ly.T_E + 3 * k + i]
            ci = ds * ek + drr * (W[ly.W_Q + k, i] - tabs[c, ly.T_P + 3 * k + i] - s * ek)
            W[ly.W_C + k, i] = ci
            pc += W[ly.W_F + k, i] * ci
            pq += W[ly.W_F + k, i] * W[ly.W_DQ + k, i]
        W[ly.W_PHI, k] = pq
        W[ly.W_PSC, k] = pc
    if not fk_sensitivity(W):
        return False, 0.0
    for q in range(3):
        ch = int(tabs[c, ly.T_CHORD + q])
        lin[jm, ly.L_G + ch] = kappa * (W[ly.W_PSC, q] + W[ly.W_PHI, 0] * W[ly.W_DPSI + 0, q]
                                     + W[ly.W_PHI, 1] * W[ly.W_DPSI + 1, q]
                                     + W[ly.W_PHI, 2] * W[ly.W_DPSI + 2, q])
        for k in range(3):
            lin[jm, ly.L_DP + 3 * k + ch] = W[ly.W_DPSI + k, q]
    return True, energy


# ---------------------------------------------------------------------------------------------
# whole arm, and one module for checks
# ---------------------------------------------------------------------------------------------


@njit(cache=True, fastmath=ly.FASTMATH)
def arm_energy(b: np.ndarray, psi: np.ndarray, s: np.ndarray, arm: ly.Arm) -> tuple[bool, float]:
    """Total potential energy of the arm at chords ``b``.

    Args:
        b: (N, 3) chords, mm.
        psi: (N, 3) FK angles, updated by the FK (warm-started from, and within
            ``FK_MAX_JUMP`` of, its entry value).
        s: (N, 3) VSJ stiffness.
        arm: the arm's :class:`~origami_ros.model.layout.Arm`.

    Returns:
        ``(ok, energy)`` in model units; ok False when the FK fails.
    """
    tabs, chir, prm = arm
    b_ini = prm[ly.P_BINI]
    N = b.shape[0]
    W = np.empty((ly.W_ROWS, 3))
    psr = psi.copy()
    lin = np.zeros((N, ly.L_LEN))
    tot = 0.0
    for j in range(N):
        ok, e = joint_eval(b, psi, psr, j, tabs, chir[j], prm, False, lin, W)
        if not ok:
            return False, 0.0
        tot += e
        for k in range(3):
            g2, _, _ = gamma_sq_derivs(b[j, k], b_ini)
            tot += 0.5 * s[j, k] * g2
    return True, tot


@njit(cache=True, fastmath=ly.FASTMATH)
def arm_hessian(b: np.ndarray, psi: np.ndarray, s: np.ndarray, arm: ly.Arm, H: np.ndarray) -> bool:
    """Exact Hessian of the arm's energy in its chords (block diagonal per module; allocating).

    Args:
        b: (N, 3) chords, mm.
        psi: (N, 3) FK angles that solve the FK at ``b`` (an equilibrium's ``psi``); not changed.
        s: (N, 3) VSJ stiffness.
        arm: the arm's :class:`~origami_ros.model.layout.Arm`.
        H: (N, 3, 3) receives module j's block ``d2E / db_jk db_jq``, model units per mm^2.

    Returns:
        False when the FK fails at ``b``.
    """
    tabs, chir, prm = arm
    b_ini = prm[ly.P_BINI]
    N = b.shape[0]
    ps = psi.copy()
    psr = psi.copy()
    lin = np.zeros((N, ly.L_LEN))
    X = np.zeros((ly.X_ROWS, 3))
    Hj = np.zeros((3, 3))
    for j in range(N):
        ok, _ = joint_eval(b, ps, psr, j, tabs, chir[j], prm, True, lin, X)
        if not ok or not joint_hessian(b, ps, j, tabs, chir[j], prm, lin, Hj, X):
            return False
        for k in range(3):
            for q in range(3):
                H[j, k, q] = Hj[k, q]
            _, _, d2 = gamma_sq_derivs(b[j, k], b_ini)
            H[j, k, k] += 0.5 * s[j, k] * d2
    return True


@njit(cache=True, fastmath=ly.FASTMATH)
def module_joint_terms(bm: np.ndarray, psi: np.ndarray, tabs: np.ndarray, c: int,
                       prm: np.ndarray) -> tuple[bool, np.ndarray, float, np.ndarray,
                                                 np.ndarray, np.ndarray]:
    """Spherical-joint term of one module with its derivatives (allocating; for checks).

    Args:
        bm: (3,) chords of the module (face order), mm.
        psi: (3,) FK start angles (also the branch-jump reference), rad.
        tabs: (2, TAB_LEN) chirality tables.
        c: chirality row of the module.
        prm: parameter vector.

    Returns:
        ``(ok, psi (3,), energy, gradient (3,), Hessian (3, 3), dpsi/db (3, 3))`` with the
        derivatives in the module's chords (face order); ``dpsi/db[k, q] = d psi_k / d b_q``.
    """
    bb, pp, pr = one_module(bm, psi)
    lin = np.zeros((1, ly.L_LEN))
    X = np.zeros((ly.X_ROWS, 3))
    H = np.zeros((3, 3))
    ok, e = joint_eval(bb, pp, pr, 0, tabs, c, prm, True, lin, X)
    if ok:
        ok = joint_hessian(bb, pp, 0, tabs, c, prm, lin, H, X)
    return (ok, pp[0].copy(), e, lin[0, ly.L_G:ly.L_G + 3].copy(), H,
            lin[0, ly.L_DP:ly.L_DP + 9].copy().reshape(3, 3))

