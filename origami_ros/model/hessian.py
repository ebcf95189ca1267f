"""Exact Hessian of the spherical-joint term: forward mode along the FK solution manifold (numba).

:func:`joint_hessian` differentiates :func:`~origami_ros.model.energy.joint_eval`'s gradient
formula along the three chord directions in four stages (tangents, link terms, forces,
assembly), at the cost of about one more gradient evaluation and no extra FK solve. Tested
against finite differences of the gradient (``test/unit/test_model_kernels.py``).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .joint_geometry import cross_dot, h_theta, link_geometry, theta_over_sin
from .kinematics import circle_points, edge_dots, fk_sensitivity, top_frame, triangle_edges
from .layout import (
    FASTMATH,
    L_TH,
    P_A,
    P_KAPPA,
    P_L,
    T_CHORD,
    T_E,
    T_P,
    W_C,
    W_DPSI,
    W_DQ,
    W_F,
    W_JINV,
    W_O,
    W_PHI,
    W_Q,
    W_R,
    X_CD,
    X_DQD,
    X_GD,
    X_OD,
    X_QD,
    X_SC,
    X_TAU,
    X_TD,
    X_TP,
    X_V,
    X_WD,
)


@njit(cache=True, fastmath=FASTMATH, inline='always')
def _hess_tangents(b: np.ndarray, jm: int, tabs: np.ndarray, c: int, prm: np.ndarray,
                   X: np.ndarray):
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


@njit(cache=True, fastmath=FASTMATH, inline='always')
def _hess_links(jm: int, tabs: np.ndarray, c: int, lin: np.ndarray, X: np.ndarray):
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
        hi, nn, u0, u1, u2, y0, y1, y2, c0, c1, c2 = link_geometry(X, tabs, c, m)
        _, _, _, sn1, cs1 = cross_dot(u0, u1, u2, y0, y1, y2)
        th1 = lin[jm, L_TH + 2 * m]
        f1 = theta_over_sin(sn1, th1)
        h1 = h_theta(sn1, cs1, th1)
        ex, ey, ez, sn2, cs2 = cross_dot(u0, u1, u2, c0, c1, c2)
        th2 = lin[jm, L_TH + 2 * m + 1]
        f2 = theta_over_sin(sn2, th2)
        h2 = h_theta(sn2, cs2, th2)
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


@njit(cache=True, fastmath=FASTMATH, inline='always')
def _hess_forces(prm: np.ndarray, X: np.ndarray):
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


@njit(cache=True, fastmath=FASTMATH, inline='always')
def _hess_assemble(tabs: np.ndarray, c: int, prm: np.ndarray, X: np.ndarray, H: np.ndarray):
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


@njit(cache=True, fastmath=FASTMATH, inline='always')
def joint_hessian(b: np.ndarray, psi: np.ndarray, jm: int, tabs: np.ndarray, c: int,
                  prm: np.ndarray, lin: np.ndarray, H: np.ndarray, X: np.ndarray) -> bool:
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
    return joint_hessian_framed(b, jm, tabs, c, prm, lin, H, X)


@njit(cache=True, fastmath=FASTMATH, inline='always')
def joint_hessian_framed(b: np.ndarray, jm: int, tabs: np.ndarray, c: int, prm: np.ndarray,
                         lin: np.ndarray, H: np.ndarray, X: np.ndarray) -> bool:
    """:func:`joint_hessian` where ``X`` already holds the circle points and the top frame.

    ``X``'s rows ``W_Q``, ``W_DQ``, ``W_R`` and ``W_O`` must be those of module row ``jm`` at
    its chords and FK angles, as :func:`~origami_ros.model.energy.joint_eval` leaves them in
    its work array (its FK returns right after the circle points at the solution, then it
    computes the top frame): the same operations on the same numbers as
    :func:`joint_hessian`'s, so the same bits, without the sines, cosines and roots. Every
    other row it reads it writes first.
    """
    if not _hess_tangents(b, jm, tabs, c, prm, X):
        return False
    _hess_links(jm, tabs, c, lin, X)
    _hess_forces(prm, X)
    _hess_assemble(tabs, c, prm, X, H)
    return True

