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
- Its Hessian is exact (:func:`joint_hessian`): forward-mode differentiation of the gradient
  formula along the three chord directions, at the cost of about one more gradient evaluation
  and no extra FK solve.

Both are tested against finite differences of the energy (``test/unit/test_model_kernels.py``) and
the energy against a plain numpy evaluation of the spec's joint angles. Rows of the work arrays
and columns of ``lin`` are named in :mod:`origami_ros.model.layout`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .kinematics import (
    circle_points,
    edge_dots,
    fk_sensitivity,
    fk_solve,
    one_module,
    top_frame,
    triangle_edges,
)
from .layout import (
    L_DP,
    L_G,
    L_LEN,
    L_TH,
    P_A,
    P_BINI,
    P_KAPPA,
    P_L,
    T_CHORD,
    T_E,
    T_LOW,
    T_P,
    T_U0,
    T_U0TOP,
    T_UP,
    W_C,
    W_DPSI,
    W_DQ,
    W_F,
    W_JINV,
    W_O,
    W_PHI,
    W_PSC,
    W_Q,
    W_R,
    W_ROWS,
    X_CD,
    X_DQD,
    X_GD,
    X_OD,
    X_QD,
    X_ROWS,
    X_SC,
    X_TAU,
    X_TD,
    X_TP,
    X_V,
    X_WD,
)

# ---------------------------------------------------------------------------------------------
# VSJ fold term (analytic)
# ---------------------------------------------------------------------------------------------


@njit(cache=True)
def gamma_sq_derivs(b, b_ini):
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


# ---------------------------------------------------------------------------------------------
# spherical-joint term: value and analytic gradient
# ---------------------------------------------------------------------------------------------


@njit(cache=True, inline='always')
def _theta_over_sin(sn, th):
    """``theta / sin(theta)`` from ``sin(theta)`` and ``theta`` (series near 0)."""
    if th < 1e-4:
        t2 = th * th
        return 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0
    return th / sn


@njit(cache=True, inline='always')
def _h_theta(sn, cs, th):
    """``(d/dtheta (theta / sin theta)) / theta`` (series near 0)."""
    if th < 1e-2:
        t2 = th * th
        return 1.0 / 3.0 + 7.0 * t2 / 90.0 + 31.0 * t2 * t2 / 2520.0
    return (sn - th * cs) / (th * sn * sn)


@njit(cache=True, inline='always')
def _link(W, tabs, c, m):
    """Geometry of link ``m`` at the points in rows ``W_Q`` and the frame in rows ``W_R``.

    Returns:
        ``(hi, nn, u, y, cr)`` flattened: the link's upper point, its length ``nn`` (mm), its
        unit direction ``u``, its rest direction ``y`` in the bottom frame and its rest
        direction ``cr = R c_top`` carried by the top frame (three components each).
    """
    lo = int(tabs[c, T_LOW + m])
    hi = int(tabs[c, T_UP + m])
    n0 = W[W_Q + hi, 0] - tabs[c, T_P + 3 * lo]
    n1 = W[W_Q + hi, 1] - tabs[c, T_P + 3 * lo + 1]
    n2 = W[W_Q + hi, 2] - tabs[c, T_P + 3 * lo + 2]
    nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    q0 = tabs[c, T_U0TOP + 3 * m]
    q1 = tabs[c, T_U0TOP + 3 * m + 1]
    q2 = tabs[c, T_U0TOP + 3 * m + 2]
    return (hi, nn, n0 / nn, n1 / nn, n2 / nn,
            tabs[c, T_U0 + 3 * m], tabs[c, T_U0 + 3 * m + 1], tabs[c, T_U0 + 3 * m + 2],
            W[W_R + 0, 0] * q0 + W[W_R + 0, 1] * q1 + W[W_R + 0, 2] * q2,
            W[W_R + 1, 0] * q0 + W[W_R + 1, 1] * q1 + W[W_R + 1, 2] * q2,
            W[W_R + 2, 0] * q0 + W[W_R + 2, 1] * q1 + W[W_R + 2, 2] * q2)


@njit(cache=True, inline='always')
def _cross_dot(u0, u1, u2, v0, v1, v2):
    """``(u x v, |u x v|, u . v)`` flattened: sine and cosine of the angle of unit vectors."""
    x = u1 * v2 - u2 * v1
    y = u2 * v0 - u0 * v2
    z = u0 * v1 - u1 * v0
    return x, y, z, math.sqrt(x * x + y * y + z * z), u0 * v0 + u1 * v1 + u2 * v2


@njit(cache=True, inline='always')
def joint_eval(b, psi, psr, jm, tabs, c, prm, grad, lin, W):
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
    a = prm[P_A]
    l = prm[P_L]
    kappa = prm[P_KAPPA]
    if grad:
        for k in range(3):
            for i in range(3):
                W[W_F + k, i] = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    acc = 0.0
    for m in range(6):
        hi, nn, u0, u1, u2, y0, y1, y2, c0, c1, c2 = _link(W, tabs, c, m)
        # lower end: angle to the rest direction in the bottom frame
        _, _, _, sn1, cs1 = _cross_dot(u0, u1, u2, y0, y1, y2)
        th1 = math.atan2(sn1, cs1)
        # upper end: angle to the rest direction carried by the top frame, c = R c_top
        ex, ey, ez, sn2, cs2 = _cross_dot(u0, u1, u2, c0, c1, c2)
        th2 = math.atan2(sn2, cs2)
        acc += th1 * th1 + th2 * th2
        if grad:
            lin[jm, L_TH + 2 * m] = th1
            lin[jm, L_TH + 2 * m + 1] = th2
            f1 = _theta_over_sin(sn1, th1) / nn
            f2 = _theta_over_sin(sn2, th2)
            g2 = f2 / nn
            W[W_F + hi, 0] -= f1 * (y0 - cs1 * u0) + g2 * (c0 - cs2 * u0)
            W[W_F + hi, 1] -= f1 * (y1 - cs1 * u1) + g2 * (c1 - cs2 * u1)
            W[W_F + hi, 2] -= f1 * (y2 - cs1 * u2) + g2 * (c2 - cs2 * u2)
            # c x d(theta2^2/2)/dc = -f2 c x u^  (= +f2 u^ x c)
            tx += f2 * ex
            ty += f2 * ey
            tz += f2 * ez
    energy = 0.5 * kappa * acc
    if not grad:
        return True, energy
    # twist of the top frame: w = M^-1 sum r_k x dQ_k, M^-1 = (2 / (3 r^2)) (I - z z^T / 2)
    zx = W[W_R + 0, 2]
    zy = W[W_R + 1, 2]
    zz = W[W_R + 2, 2]
    sc = 2.0 / (l * l)            # 2 / (3 r^2) with r^2 = l^2 / 3
    tdz = 0.5 * (tx * zx + ty * zy + tz * zz)
    tx = sc * (tx - tdz * zx)
    ty = sc * (ty - tdz * zy)
    tz = sc * (tz - tdz * zz)
    ll = l * l
    # forces f_k = Gam_k + tau' x r_k (in W_F); chord sensitivities C_k; the forces along the
    # circles (phi_k) and along the chords at fixed psi
    for k in range(3):
        rx = W[W_Q + k, 0] - W[W_O, 0]
        ry = W[W_Q + k, 1] - W[W_O, 1]
        rz = W[W_Q + k, 2] - W[W_O, 2]
        W[W_F + k, 0] += ty * rz - tz * ry
        W[W_F + k, 1] += tz * rx - tx * rz
        W[W_F + k, 2] += tx * ry - ty * rx
        beta = b[jm, int(tabs[c, T_CHORD + k])]
        s = (a * a - beta * beta + ll) / (2.0 * l)
        rho = math.sqrt(a * a - s * s)
        ds = -beta / l
        drr = -s * ds / (rho * rho)          # (d rho / d beta) / rho
        pc = 0.0
        pq = 0.0
        for i in range(3):
            ek = tabs[c, T_E + 3 * k + i]
            ci = ds * ek + drr * (W[W_Q + k, i] - tabs[c, T_P + 3 * k + i] - s * ek)
            W[W_C + k, i] = ci
            pc += W[W_F + k, i] * ci
            pq += W[W_F + k, i] * W[W_DQ + k, i]
        W[W_PHI, k] = pq
        W[W_PSC, k] = pc
    if not fk_sensitivity(W):
        return False, 0.0
    for q in range(3):
        ch = int(tabs[c, T_CHORD + q])
        lin[jm, L_G + ch] = kappa * (W[W_PSC, q] + W[W_PHI, 0] * W[W_DPSI + 0, q]
                                     + W[W_PHI, 1] * W[W_DPSI + 1, q]
                                     + W[W_PHI, 2] * W[W_DPSI + 2, q])
        for k in range(3):
            lin[jm, L_DP + 3 * k + ch] = W[W_DPSI + k, q]
    return True, energy


# ---------------------------------------------------------------------------------------------
# spherical-joint term: exact Hessian (forward mode along the FK solution manifold)
# ---------------------------------------------------------------------------------------------


@njit(cache=True, inline='always')
def _hess_tangents(b, jm, tabs, c, prm, X):
    """Stage 1 of :func:`joint_hessian`: circle data, FK sensitivity and first-order tangents.

    Along direction ``j`` (``beta_dot = e_j``, ``psi_dot = D e_j``) fills the tangents of Q,
    dQ/dpsi, dQ/dbeta, the centroid and the twist of the top frame (rows ``X_QD``, ``X_DQD``,
    ``X_CD``, ``X_OD``, ``X_WD``). Returns False when ``F_psi`` is singular.
    """
    a = prm[P_A]
    l = prm[P_L]
    ll = l * l
    d2s = -1.0 / l
    for k in range(3):
        beta = b[jm, int(tabs[c, T_CHORD + k])]
        s = (a * a - beta * beta + ll) / (2.0 * l)
        rho = math.sqrt(a * a - s * s)
        ds = -beta / l
        drho = -s * ds / rho
        d2rho = -(ds * ds + s * d2s + drho * drho) / rho
        X[X_SC + k, 0] = drho
        X[X_SC + k, 1] = d2rho
        X[X_SC + k, 2] = rho
        for i in range(3):
            ek = tabs[c, T_E + 3 * k + i]
            v = (X[W_Q + k, i] - tabs[c, T_P + 3 * k + i] - s * ek) / rho
            X[X_V + k, i] = v
            X[W_C + k, i] = ds * ek + drho * v
    if not fk_sensitivity(X):
        return False
    sc = 2.0 / ll
    zx = X[W_R + 0, 2]
    zy = X[W_R + 1, 2]
    zz = X[W_R + 2, 2]
    for j in range(3):
        for i in range(3):
            X[X_OD + j, i] = 0.0
        for k in range(3):
            bd = 1.0 if k == j else 0.0
            pd = X[W_DPSI + k, j]
            drho = X[X_SC + k, 0]
            d2rho = X[X_SC + k, 1]
            rho = X[X_SC + k, 2]
            for i in range(3):
                vp = X[W_DQ + k, i] / rho
                X[X_QD + 3 * j + k, i] = X[W_C + k, i] * bd + X[W_DQ + k, i] * pd
                X[X_DQD + 3 * j + k, i] = drho * vp * bd - rho * X[X_V + k, i] * pd
                X[X_CD + 3 * j + k, i] = ((d2s * tabs[c, T_E + 3 * k + i]
                                           + d2rho * X[X_V + k, i]) * bd + drho * vp * pd)
                X[X_OD + j, i] += X[X_QD + 3 * j + k, i] / 3.0
        mx = 0.0
        my = 0.0
        mz = 0.0
        for k in range(3):
            rx = X[W_Q + k, 0] - X[W_O, 0]
            ry = X[W_Q + k, 1] - X[W_O, 1]
            rz = X[W_Q + k, 2] - X[W_O, 2]
            qx = X[X_QD + 3 * j + k, 0]
            qy = X[X_QD + 3 * j + k, 1]
            qz = X[X_QD + 3 * j + k, 2]
            mx += ry * qz - rz * qy
            my += rz * qx - rx * qz
            mz += rx * qy - ry * qx
        mdz = 0.5 * (mx * zx + my * zy + mz * zz)
        X[X_WD + j, 0] = sc * (mx - mdz * zx)
        X[X_WD + j, 1] = sc * (my - mdz * zy)
        X[X_WD + j, 2] = sc * (mz - mdz * zz)
    return True


@njit(cache=True, inline='always')
def _hess_links(jm, tabs, c, lin, X):
    """Stage 2 of :func:`joint_hessian`: link terms ``Gam_k``, the torque and their tangents.

    Uses the joint angles that :func:`joint_eval` left in ``lin[jm]``; fills rows ``W_F``
    (``Gam_k``), ``X_GD`` (tangents of ``Gam_k``), ``X_TAU`` and ``X_TD``.
    """
    for k in range(9):
        for i in range(3):
            X[X_GD + k, i] = 0.0
    for k in range(3):
        for i in range(3):
            X[W_F + k, i] = 0.0
            X[X_TAU, i] = 0.0
            X[X_TD + k, i] = 0.0
    for m in range(6):
        hi, nn, u0, u1, u2, y0, y1, y2, c0, c1, c2 = _link(X, tabs, c, m)
        _, _, _, sn1, cs1 = _cross_dot(u0, u1, u2, y0, y1, y2)
        th1 = lin[jm, L_TH + 2 * m]
        f1 = _theta_over_sin(sn1, th1)
        h1 = _h_theta(sn1, cs1, th1)
        ex, ey, ez, sn2, cs2 = _cross_dot(u0, u1, u2, c0, c1, c2)
        th2 = lin[jm, L_TH + 2 * m + 1]
        f2 = _theta_over_sin(sn2, th2)
        h2 = _h_theta(sn2, cs2, th2)
        # A1 = (y - cs1 u) / nn, A2 = (c - cs2 u) / nn; Gam_hi -= f1 A1 + f2 A2; tau += f2 u x c
        p0 = (y0 - cs1 * u0) / nn
        p1 = (y1 - cs1 * u1) / nn
        p2 = (y2 - cs1 * u2) / nn
        r0 = (c0 - cs2 * u0) / nn
        r1 = (c1 - cs2 * u1) / nn
        r2 = (c2 - cs2 * u2) / nn
        X[W_F + hi, 0] -= f1 * p0 + f2 * r0
        X[W_F + hi, 1] -= f1 * p1 + f2 * r1
        X[W_F + hi, 2] -= f1 * p2 + f2 * r2
        X[X_TAU, 0] += f2 * ex
        X[X_TAU, 1] += f2 * ey
        X[X_TAU, 2] += f2 * ez
        for j in range(3):
            nd0 = X[X_QD + 3 * j + hi, 0]
            nd1 = X[X_QD + 3 * j + hi, 1]
            nd2 = X[X_QD + 3 * j + hi, 2]
            ndn = (u0 * nd0 + u1 * nd1 + u2 * nd2) / nn
            ud0 = nd0 / nn - u0 * ndn
            ud1 = nd1 / nn - u1 * ndn
            ud2 = nd2 / nn - u2 * ndn
            cs1d = ud0 * y0 + ud1 * y1 + ud2 * y2
            f1d = -h1 * f1 * cs1d
            w0 = X[X_WD + j, 0]
            w1 = X[X_WD + j, 1]
            w2 = X[X_WD + j, 2]
            cd0 = w1 * c2 - w2 * c1
            cd1 = w2 * c0 - w0 * c2
            cd2 = w0 * c1 - w1 * c0
            cs2d = ud0 * c0 + ud1 * c1 + ud2 * c2 + u0 * cd0 + u1 * cd1 + u2 * cd2
            f2d = -h2 * f2 * cs2d
            # d/dt (y - cs1 u) / nn = (-cs1d u - cs1 ud) / nn - A1 ndn
            pd0 = (-cs1d * u0 - cs1 * ud0) / nn - p0 * ndn
            pd1 = (-cs1d * u1 - cs1 * ud1) / nn - p1 * ndn
            pd2 = (-cs1d * u2 - cs1 * ud2) / nn - p2 * ndn
            rd0 = (cd0 - cs2d * u0 - cs2 * ud0) / nn - r0 * ndn
            rd1 = (cd1 - cs2d * u1 - cs2 * ud1) / nn - r1 * ndn
            rd2 = (cd2 - cs2d * u2 - cs2 * ud2) / nn - r2 * ndn
            X[X_GD + 3 * j + hi, 0] -= f1d * p0 + f1 * pd0 + f2d * r0 + f2 * rd0
            X[X_GD + 3 * j + hi, 1] -= f1d * p1 + f1 * pd1 + f2d * r1 + f2 * rd1
            X[X_GD + 3 * j + hi, 2] -= f1d * p2 + f1 * pd2 + f2d * r2 + f2 * rd2
            # d/dt f2 u x c = f2d u x c + f2 (ud x c + u x cd)
            X[X_TD + j, 0] += f2d * ex + f2 * (ud1 * c2 - ud2 * c1 + u1 * cd2 - u2 * cd1)
            X[X_TD + j, 1] += f2d * ey + f2 * (ud2 * c0 - ud0 * c2 + u2 * cd0 - u0 * cd2)
            X[X_TD + j, 2] += f2d * ez + f2 * (ud0 * c1 - ud1 * c0 + u0 * cd1 - u1 * cd0)


@njit(cache=True, inline='always')
def _hess_forces(prm, X):
    """Stage 3 of :func:`joint_hessian`: forces ``f_k = Gam_k + tau' x r_k`` and tangents.

    ``tau' = M^-1 tau`` into ``X_TP`` (tangents into ``X_TD``), forces into ``W_F`` (tangents
    into ``X_GD``), ``phi_k = f_k . dQ_k`` into ``W_PHI``.
    """
    l = prm[P_L]
    sc = 2.0 / (l * l)
    zx = X[W_R + 0, 2]
    zy = X[W_R + 1, 2]
    zz = X[W_R + 2, 2]
    # tau' = sc (tau - (z.tau) z / 2) and its tangents
    ztau = zx * X[X_TAU, 0] + zy * X[X_TAU, 1] + zz * X[X_TAU, 2]
    X[X_TP, 0] = sc * (X[X_TAU, 0] - 0.5 * ztau * zx)
    X[X_TP, 1] = sc * (X[X_TAU, 1] - 0.5 * ztau * zy)
    X[X_TP, 2] = sc * (X[X_TAU, 2] - 0.5 * ztau * zz)
    for j in range(3):
        zdx = X[X_WD + j, 1] * zz - X[X_WD + j, 2] * zy
        zdy = X[X_WD + j, 2] * zx - X[X_WD + j, 0] * zz
        zdz = X[X_WD + j, 0] * zy - X[X_WD + j, 1] * zx
        ztd = (zdx * X[X_TAU, 0] + zdy * X[X_TAU, 1] + zdz * X[X_TAU, 2]
               + zx * X[X_TD + j, 0] + zy * X[X_TD + j, 1] + zz * X[X_TD + j, 2])
        t0 = sc * (X[X_TD + j, 0] - 0.5 * ztd * zx - 0.5 * ztau * zdx)
        t1 = sc * (X[X_TD + j, 1] - 0.5 * ztd * zy - 0.5 * ztau * zdy)
        t2 = sc * (X[X_TD + j, 2] - 0.5 * ztd * zz - 0.5 * ztau * zdz)
        X[X_TD + j, 0] = t0
        X[X_TD + j, 1] = t1
        X[X_TD + j, 2] = t2
    for k in range(3):
        rx = X[W_Q + k, 0] - X[W_O, 0]
        ry = X[W_Q + k, 1] - X[W_O, 1]
        rz = X[W_Q + k, 2] - X[W_O, 2]
        for j in range(3):
            rdx = X[X_QD + 3 * j + k, 0] - X[X_OD + j, 0]
            rdy = X[X_QD + 3 * j + k, 1] - X[X_OD + j, 1]
            rdz = X[X_QD + 3 * j + k, 2] - X[X_OD + j, 2]
            X[X_GD + 3 * j + k, 0] += (X[X_TD + j, 1] * rz - X[X_TD + j, 2] * ry
                                       + X[X_TP, 1] * rdz - X[X_TP, 2] * rdy)
            X[X_GD + 3 * j + k, 1] += (X[X_TD + j, 2] * rx - X[X_TD + j, 0] * rz
                                       + X[X_TP, 2] * rdx - X[X_TP, 0] * rdz)
            X[X_GD + 3 * j + k, 2] += (X[X_TD + j, 0] * ry - X[X_TD + j, 1] * rx
                                       + X[X_TP, 0] * rdy - X[X_TP, 1] * rdx)
        X[W_F + k, 0] += X[X_TP, 1] * rz - X[X_TP, 2] * ry
        X[W_F + k, 1] += X[X_TP, 2] * rx - X[X_TP, 0] * rz
        X[W_F + k, 2] += X[X_TP, 0] * ry - X[X_TP, 1] * rx
        X[W_PHI, k] = (X[W_F + k, 0] * X[W_DQ + k, 0] + X[W_F + k, 1] * X[W_DQ + k, 1]
                       + X[W_F + k, 2] * X[W_DQ + k, 2])


@njit(cache=True, inline='always')
def _hess_assemble(tabs, c, prm, X, H):
    """Stage 4 of :func:`joint_hessian`: the directional derivatives of the gradient into H.

    Column q along direction j: ``ps_q-dot + sum_k (phi_k-dot D_kq + phi_k D-dot_kq)`` with
    ``D-dot = -F_psi^-1 (F_psi-dot D + F_beta-dot)``.
    """
    kappa = prm[P_KAPPA]
    d = triangle_edges(X, W_Q)
    # F_psi^-1 read into locals once, not from X at each of its 27 uses per direction
    j00, j01, j02 = X[W_JINV, 0], X[W_JINV, 1], X[W_JINV, 2]
    j10, j11, j12 = X[W_JINV + 1, 0], X[W_JINV + 1, 1], X[W_JINV + 1, 2]
    j20, j21, j22 = X[W_JINV + 2, 0], X[W_JINV + 2, 1], X[W_JINV + 2, 2]
    for j in range(3):
        # F_psi-dot and F_beta-dot (halved): tangent edges with the vectors, edges with the
        # tangent vectors
        e = triangle_edges(X, X_QD + 3 * j)
        t0, t1, t2, t3, t4, t5 = edge_dots(e, X, W_DQ)
        v0, v1, v2, v3, v4, v5 = edge_dots(d, X, X_DQD + 3 * j)
        a0d, b1d, a1d, b2d, a2d, b0d = t0 + v0, t1 + v1, t2 + v2, t3 + v3, t4 + v4, t5 + v5
        t0, t1, t2, t3, t4, t5 = edge_dots(e, X, W_C)
        v0, v1, v2, v3, v4, v5 = edge_dots(d, X, X_CD + 3 * j)
        A0d, B1d, A1d, B2d, A2d, B0d = t0 + v0, t1 + v1, t2 + v2, t3 + v3, t4 + v4, t5 + v5
        # phi_k-dot (into the centroid-tangent row, no longer needed)
        for k in range(3):
            kk = 3 * j + k
            X[X_OD + j, k] = (X[X_GD + kk, 0] * X[W_DQ + k, 0] + X[X_GD + kk, 1] * X[W_DQ + k, 1]
                              + X[X_GD + kk, 2] * X[W_DQ + k, 2]
                              + X[W_F + k, 0] * X[X_DQD + kk, 0]
                              + X[W_F + k, 1] * X[X_DQD + kk, 1]
                              + X[W_F + k, 2] * X[X_DQD + kk, 2])
        for q in range(3):
            fb0 = A0d if q == 0 else (-B1d if q == 1 else 0.0)
            fb1 = 0.0 if q == 0 else (A1d if q == 1 else -B2d)
            fb2 = -B0d if q == 0 else (0.0 if q == 1 else A2d)
            m0 = a0d * X[W_DPSI + 0, q] - b1d * X[W_DPSI + 1, q] + fb0
            m1 = a1d * X[W_DPSI + 1, q] - b2d * X[W_DPSI + 2, q] + fb1
            m2 = -b0d * X[W_DPSI + 0, q] + a2d * X[W_DPSI + 2, q] + fb2
            dd0 = -(j00 * m0 + j01 * m1 + j02 * m2)
            dd1 = -(j10 * m0 + j11 * m1 + j12 * m2)
            dd2 = -(j20 * m0 + j21 * m1 + j22 * m2)
            acc = 0.0
            acc += X[W_PHI, 0] * dd0 + X[X_OD + j, 0] * X[W_DPSI + 0, q]
            acc += X[W_PHI, 1] * dd1 + X[X_OD + j, 1] * X[W_DPSI + 1, q]
            acc += X[W_PHI, 2] * dd2 + X[X_OD + j, 2] * X[W_DPSI + 2, q]
            kq = 3 * j + q
            acc += (X[X_GD + kq, 0] * X[W_C + q, 0] + X[X_GD + kq, 1] * X[W_C + q, 1]
                    + X[X_GD + kq, 2] * X[W_C + q, 2] + X[W_F + q, 0] * X[X_CD + kq, 0]
                    + X[W_F + q, 1] * X[X_CD + kq, 1] + X[W_F + q, 2] * X[X_CD + kq, 2])
            H[int(tabs[c, T_CHORD + q]), int(tabs[c, T_CHORD + j])] = kappa * acc
    for i in range(3):
        for j in range(i + 1, 3):
            v = 0.5 * (H[i, j] + H[j, i])
            H[i, j] = v
            H[j, i] = v


@njit(cache=True, inline='always')
def joint_hessian(b, psi, jm, tabs, c, prm, lin, H, X):
    """Exact Hessian of the spherical-joint term of module row ``jm`` (3x3, face order).

    Forward-mode differentiation of :func:`joint_eval`'s gradient along the FK solution
    manifold: the three tangent directions are ``beta_dot = e_j``,
    ``psi_dot = d psi / d beta e_j``; along them the top plate moves rigidly, so the frame turns
    with the twist of the top points' tangents, and every quantity of the gradient formula
    (link directions, rest directions ``c = R c_top``, ``theta / sin theta``, the torque
    term, ``dQ/dpsi``, ``dQ/dbeta`` and the FK sensitivity ``-F_psi^-1 F_beta``) gets its
    directional derivative in closed form; no transcendental function is evaluated beyond
    the gradient's own.

    Args:
        b: (N, 3) chords, mm.
        psi: (N, 3) FK angles; row ``jm`` must solve the FK at ``b[jm]``.
        jm: module row.
        tabs: (2, TAB_LEN) chirality tables.
        c: chirality row of the module.
        prm: parameter vector.
        lin: (N, L_LEN) with the joint angles :func:`joint_eval` computed at the same point.
        H: (3, 3) receives the Hessian, model units per mm^2.
        X: (X_ROWS, 3) work array.

    Returns:
        False when a circle does not exist or ``F_psi`` is singular.
    """
    if not circle_points(b, psi, jm, tabs, c, prm, X):
        return False
    top_frame(X)
    if not _hess_tangents(b, jm, tabs, c, prm, X):
        return False
    _hess_links(jm, tabs, c, lin, X)
    _hess_forces(prm, X)
    _hess_assemble(tabs, c, prm, X, H)
    return True


# ---------------------------------------------------------------------------------------------
# whole arm, and one module for checks
# ---------------------------------------------------------------------------------------------


@njit(cache=True)
def arm_energy(b, psi, s, arm):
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
    b_ini = prm[P_BINI]
    N = b.shape[0]
    W = np.empty((W_ROWS, 3))
    psr = psi.copy()
    lin = np.zeros((N, L_LEN))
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


@njit(cache=True)
def arm_hessian(b, psi, s, arm, H):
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
    b_ini = prm[P_BINI]
    N = b.shape[0]
    ps = psi.copy()
    psr = psi.copy()
    lin = np.zeros((N, L_LEN))
    X = np.zeros((X_ROWS, 3))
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


@njit(cache=True)
def module_joint_terms(bm, psi, tabs, c, prm):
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
    lin = np.zeros((1, L_LEN))
    X = np.zeros((X_ROWS, 3))
    H = np.zeros((3, 3))
    ok, e = joint_eval(bb, pp, pr, 0, tabs, c, prm, True, lin, X)
    if ok:
        ok = joint_hessian(bb, pp, 0, tabs, c, prm, lin, H, X)
    return (ok, pp[0].copy(), e, lin[0, L_G:L_G + 3].copy(), H,
            lin[0, L_DP:L_DP + 9].copy().reshape(3, 3))

