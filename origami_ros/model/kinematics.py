"""Module kinematics: forward kinematics of the 3-3 Stewart platform and its Jacobian.

A module's shape follows from its three chords. Top joint point ``Q_k`` is tied to ``P_k`` by
the vertical link (length ``a``) and to one bottom point by its diagonal (chord ``beta_k``), so
it lies on a circle about a bottom-triangle edge:
``Q_k = P_k + s(beta) e_k + rho(beta) (cos psi_k w_k + sin psi_k z)``. Its angle ``psi_k`` on
that circle is the FK unknown; the three equations ``F_i = |Q_i - Q_j|^2 - l^2 = 0`` are solved
by Newton from the previous ``psi``. The assembly mode connected to the rest shape is followed
by always warm-starting and by rejecting FK solutions further than ``FK_MAX_JUMP`` from the
reference angles (another assembly mode).

The FK Jacobians ``F_psi`` and ``F_beta`` have the same cyclic sparsity
``[[a0, -b1, 0], [0, a1, -b2], [-b0, 0, a2]]`` (edge vectors of the top triangle dotted with
``dQ/dpsi`` resp. ``dQ/dbeta``): :func:`edge_dots` builds such a matrix from the edges
(:func:`triangle_edges`, computed once for all the matrices of one triangle) and rows of a work
array, :func:`cyclic_solve` solves with it (the FK Newton step) and :func:`cyclic_inverse`
inverts it, both in closed form, and :func:`fk_sensitivity` gives the FK sensitivity
``d psi / d beta = -F_psi^-1 F_beta`` that the energy's gradient and Hessian use.

The hot functions take the (N, 3) arrays and a module row index ``jm`` rather than row views
(``b[jm]``): every array view costs numba an atomic reference-count update, which was a large
share of the run time. Work-array rows are named in :mod:`origami_ros.model.layout`.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .layout import (
    FASTMATH,
    P_A,
    P_BASE,
    P_L,
    P_PLATE,
    P_STACK,
    P_TIP,
    T_CHORD,
    T_E,
    T_P,
    T_W,
    W_C,
    W_DPSI,
    W_DQ,
    W_JINV,
    W_O,
    W_Q,
    W_R,
    W_ROWS,
    Arm,
)

FK_TOL = 1e-11       # mm^2, FK residual tolerance (|Q_i - Q_j|^2 - l^2)
FK_MAX_ITER = 30
FK_MAX_JUMP = 0.6    # rad, an FK solve that moves psi further is treated as a branch jump


@njit(cache=True, fastmath=FASTMATH, inline='always')
def circle_points(b: np.ndarray, psi: np.ndarray, jm: int, tabs: np.ndarray, c: int,
                  prm: np.ndarray, W: np.ndarray) -> bool:
    """Top joint points of module row ``jm`` at its circle angles.

    Args:
        b: (N, 3) chords, mm.
        psi: (N, 3) circle angles, rad.
        jm: module row.
        tabs: (2, TAB_LEN) chirality tables; ``c`` the module's row.
        c: chirality row of the module.
        prm: parameter vector.
        W: work array; receives ``Q_k`` (rows ``W_Q``) and ``dQ_k / dpsi_k`` (rows ``W_DQ``).

    Returns:
        False when a circle does not exist (chord out of reach).
    """
    a = prm[P_A]
    l = prm[P_L]
    for k in range(3):
        beta = b[jm, int(tabs[c, T_CHORD + k])]
        s = (a * a - beta * beta + l * l) / (2.0 * l)
        rho2 = a * a - s * s
        if rho2 <= 0.0:
            return False
        rho = math.sqrt(rho2)
        cp = math.cos(psi[jm, k])
        sp = math.sin(psi[jm, k])
        for i in range(3):
            C = tabs[c, T_P + 3 * k + i] + s * tabs[c, T_E + 3 * k + i]
            w = tabs[c, T_W + 3 * k + i]
            z = 1.0 if i == 2 else 0.0
            W[W_Q + k, i] = C + rho * (cp * w + sp * z)
            W[W_DQ + k, i] = rho * (-sp * w + cp * z)
    return True


@njit(cache=True, fastmath=FASTMATH, inline='always')
def triangle_edges(A: np.ndarray,
                   p: int) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Edges ``d01 = A[p] - A[p+1]``, ``d12 = A[p+1] - A[p+2]``, ``d20 = A[p+2] - A[p]``.

    Returns:
        The nine components ``(d01x, d01y, d01z, d12x, ..., d20z)``.
    """
    return (A[p, 0] - A[p + 1, 0], A[p, 1] - A[p + 1, 1], A[p, 2] - A[p + 1, 2],
            A[p + 1, 0] - A[p + 2, 0], A[p + 1, 1] - A[p + 2, 1], A[p + 1, 2] - A[p + 2, 2],
            A[p + 2, 0] - A[p, 0], A[p + 2, 1] - A[p, 1], A[p + 2, 2] - A[p, 2])


@njit(cache=True, fastmath=FASTMATH, inline='always')
def edge_dots(e: tuple[float, ...], A: np.ndarray,
              v: int) -> tuple[float, float, float, float, float, float]:
    """Entries of a cyclic FK Jacobian from triangle edges and rows of a work array.

    With the top-triangle edges ``d01``, ``d12``, ``d20`` and the vectors ``v_k``, the matrix
    ``[[a0, -b1, 0], [0, a1, -b2], [-b0, 0, a2]]`` is half the derivative of the FK residuals
    along ``v``.

    Args:
        e: the edges ``(d01x, d01y, d01z, d12x, ..., d20z)`` of :func:`triangle_edges`.
        A: work array holding the vectors ``v_k = A[v + k]``.
        v: first row of the vectors.

    Returns:
        ``(a0, b1, a1, b2, a2, b0)`` = ``(d01.v0, d01.v1, d12.v1, d12.v2, d20.v2, d20.v0)``.
    """
    d01x, d01y, d01z, d12x, d12y, d12z, d20x, d20y, d20z = e
    return (d01x * A[v, 0] + d01y * A[v, 1] + d01z * A[v, 2],
            d01x * A[v + 1, 0] + d01y * A[v + 1, 1] + d01z * A[v + 1, 2],
            d12x * A[v + 1, 0] + d12y * A[v + 1, 1] + d12z * A[v + 1, 2],
            d12x * A[v + 2, 0] + d12y * A[v + 2, 1] + d12z * A[v + 2, 2],
            d20x * A[v + 2, 0] + d20y * A[v + 2, 1] + d20z * A[v + 2, 2],
            d20x * A[v, 0] + d20y * A[v, 1] + d20z * A[v, 2])


@njit(cache=True, fastmath=FASTMATH, inline='always')
def cyclic_inverse(a0: float, b1: float, a1: float, b2: float, a2: float, b0: float,
                   out: np.ndarray, row: int) -> bool:
    """Closed-form inverse of ``[[a0, -b1, 0], [0, a1, -b2], [-b0, 0, a2]]`` into rows ``row``.

    Returns:
        False (nothing written) when the matrix is singular.
    """
    det = a0 * a1 * a2 - b1 * b2 * b0
    if abs(det) < 1e-300:
        return False
    inv = 1.0 / det
    out[row, 0] = a1 * a2 * inv
    out[row, 1] = b1 * a2 * inv
    out[row, 2] = b1 * b2 * inv
    out[row + 1, 0] = b2 * b0 * inv
    out[row + 1, 1] = a0 * a2 * inv
    out[row + 1, 2] = a0 * b2 * inv
    out[row + 2, 0] = a1 * b0 * inv
    out[row + 2, 1] = b1 * b0 * inv
    out[row + 2, 2] = a0 * a1 * inv
    return True


@njit(cache=True, fastmath=FASTMATH, inline='always')
def cyclic_solve(a0: float, b1: float, a1: float, b2: float, a2: float, b0: float, f0: float,
                 f1: float, f2: float) -> tuple[bool, float, float, float]:
    """``x = M^-1 f`` for ``M = [[a0, -b1, 0], [0, a1, -b2], [-b0, 0, a2]]`` (closed form).

    Returns:
        ``(ok, x0, x1, x2)``; ok False (x zero) when M is singular.
    """
    det = a0 * a1 * a2 - b1 * b2 * b0
    if abs(det) < 1e-300:
        return False, 0.0, 0.0, 0.0
    return (True, (a1 * a2 * f0 + b1 * a2 * f1 + b1 * b2 * f2) / det,
            (b2 * b0 * f0 + a0 * a2 * f1 + a0 * b2 * f2) / det,
            (a1 * b0 * f0 + b1 * b0 * f1 + a0 * a1 * f2) / det)


@njit(cache=True, fastmath=FASTMATH, inline='always')
def fk_solve(b: np.ndarray, psi: np.ndarray, psr: np.ndarray, jm: int, tabs: np.ndarray, c: int,
             prm: np.ndarray, W: np.ndarray) -> bool:
    """Newton solve of the FK of module row ``jm``, in place from ``psi[jm]``.

    Args:
        b: (N, 3) chords, mm.
        psi: (N, 3) circle angles, rad; row ``jm`` is the start (a warm start or a tangent
            prediction) and receives the solution.
        psr: (N, 3) reference angles (the last accepted FK solution): the solution must lie
            within ``FK_MAX_JUMP`` of ``psr[jm]``. May be ``psi`` itself only if that row is
            not changed before the call.
        jm: module row.
        tabs: (2, TAB_LEN) chirality tables.
        c: chirality row of the module.
        prm: parameter vector.
        W: work array; rows ``W_Q``, ``W_DQ`` hold Q and dQ/dpsi at the solution.

    Returns:
        False (``psi[jm]`` restored to its entry value) when the FK does not converge, a circle
        does not exist, or the solution jumped (another assembly mode).
    """
    p0 = psi[jm, 0]
    p1 = psi[jm, 1]
    p2 = psi[jm, 2]
    r0 = psr[jm, 0]
    r1 = psr[jm, 1]
    r2 = psr[jm, 2]
    l = prm[P_L]
    ll = l * l
    for _ in range(FK_MAX_ITER):
        if not circle_points(b, psi, jm, tabs, c, prm, W):
            break
        e = triangle_edges(W, W_Q)
        d01x, d01y, d01z, d12x, d12y, d12z, d20x, d20y, d20z = e
        F0 = d01x * d01x + d01y * d01y + d01z * d01z - ll
        F1 = d12x * d12x + d12y * d12y + d12z * d12z - ll
        F2 = d20x * d20x + d20y * d20y + d20z * d20z - ll
        if max(abs(F0), abs(F1), abs(F2)) < FK_TOL:
            if (abs(psi[jm, 0] - r0) > FK_MAX_JUMP or abs(psi[jm, 1] - r1) > FK_MAX_JUMP
                    or abs(psi[jm, 2] - r2) > FK_MAX_JUMP):
                break
            return True
        # Newton step psi -= F_psi^-1 F, F_psi twice the cyclic matrix of dQ/dpsi
        a0, b1, a1, b2, a2, b0 = edge_dots(e, W, W_DQ)
        ok, x0, x1, x2 = cyclic_solve(a0, b1, a1, b2, a2, b0, F0, F1, F2)
        if not ok:
            break
        psi[jm, 0] -= 0.5 * x0
        psi[jm, 1] -= 0.5 * x1
        psi[jm, 2] -= 0.5 * x2
    psi[jm, 0] = p0
    psi[jm, 1] = p1
    psi[jm, 2] = p2
    return False


@njit(cache=True, fastmath=FASTMATH, inline='always')
def fk_sensitivity(W: np.ndarray) -> bool:
    """FK sensitivity ``d psi / d beta = -F_psi^-1 F_beta`` at an FK solution.

    Reads Q (rows ``W_Q``), dQ/dpsi (``W_DQ``) and dQ/dbeta at fixed psi (``W_C``); writes the
    inverse of the halved ``F_psi`` into rows ``W_JINV`` and ``D[k, q] = d psi_k / d beta_q``
    (``beta_q`` the chord of ``Q_q``) into rows ``W_DPSI``. The factor 2 of both Jacobians
    cancels.

    Returns:
        False when ``F_psi`` is singular.
    """
    e = triangle_edges(W, W_Q)
    a0, b1, a1, b2, a2, b0 = edge_dots(e, W, W_DQ)
    A0, B1, A1, B2, A2, B0 = edge_dots(e, W, W_C)
    if not cyclic_inverse(a0, b1, a1, b2, a2, b0, W, W_JINV):
        return False
    # F_beta = [[A0, -B1, 0], [0, A1, -B2], [-B0, 0, A2]] (columns: beta_0..2)
    for k in range(3):
        j0 = W[W_JINV + k, 0]
        j1 = W[W_JINV + k, 1]
        j2 = W[W_JINV + k, 2]
        W[W_DPSI + k, 0] = -(j0 * A0 - j2 * B0)
        W[W_DPSI + k, 1] = -(-j0 * B1 + j1 * A1)
        W[W_DPSI + k, 2] = -(-j1 * B2 + j2 * A2)
    return True


@njit(cache=True, fastmath=FASTMATH, inline='always')
def top_frame(W: np.ndarray) -> None:
    """Top joint frame of the points in rows ``W_Q``: R into rows ``W_R``, o into ``W_O``.

    x points from the centroid to ``Q_1``, z along the normal of the top triangle.
    """
    for i in range(3):
        W[W_O, i] = (W[W_Q, i] + W[W_Q + 1, i] + W[W_Q + 2, i]) / 3.0
    x0 = W[W_Q, 0] - W[W_O, 0]
    x1 = W[W_Q, 1] - W[W_O, 1]
    x2 = W[W_Q, 2] - W[W_O, 2]
    n = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0 /= n
    x1 /= n
    x2 /= n
    u0 = W[W_Q + 1, 0] - W[W_Q, 0]
    u1 = W[W_Q + 1, 1] - W[W_Q, 1]
    u2 = W[W_Q + 1, 2] - W[W_Q, 2]
    v0 = W[W_Q + 2, 0] - W[W_Q, 0]
    v1 = W[W_Q + 2, 1] - W[W_Q, 1]
    v2 = W[W_Q + 2, 2] - W[W_Q, 2]
    z0 = u1 * v2 - u2 * v1
    z1 = u2 * v0 - u0 * v2
    z2 = u0 * v1 - u1 * v0
    n = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
    z0 /= n
    z1 /= n
    z2 /= n
    W[W_R + 0, 0] = x0
    W[W_R + 1, 0] = x1
    W[W_R + 2, 0] = x2
    W[W_R + 0, 1] = z1 * x2 - z2 * x1
    W[W_R + 1, 1] = z2 * x0 - z0 * x2
    W[W_R + 2, 1] = z0 * x1 - z1 * x0
    W[W_R + 0, 2] = z0
    W[W_R + 1, 2] = z1
    W[W_R + 2, 2] = z2


@njit(cache=True, fastmath=FASTMATH)
def one_module(bm: np.ndarray, psi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One module's chords and angles (3,) as the (1, 3) arrays the kernels take.

    Returns:
        ``(b, psi, psi_ref)``: copies; ``psi_ref`` is the branch-jump reference.
    """
    bb = np.empty((1, 3))
    pp = np.empty((1, 3))
    for i in range(3):
        bb[0, i] = bm[i]
        pp[0, i] = psi[i]
    return bb, pp, pp.copy()


@njit(cache=True, fastmath=FASTMATH)
def module_fk(bm: np.ndarray, psi: np.ndarray, tabs: np.ndarray, c: int,
              prm: np.ndarray) -> tuple[bool, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """FK of one module (allocating; for checks, not on the solver's path).

    Args:
        bm: (3,) chords of the module, mm.
        psi: (3,) start angles, rad (also the reference for the branch-jump guard).
        tabs: (2, TAB_LEN) chirality tables.
        c: chirality row of the module.
        prm: parameter vector.

    Returns:
        ``(ok, psi (3,), Q (3, 3), R (3, 3), o (3,))``: the solved angles, the top joint points
        and the top joint frame, all in the module's bottom joint frame (mm).
    """
    W = np.zeros((W_ROWS, 3))
    bb, pp, pr = one_module(bm, psi)
    ok = fk_solve(bb, pp, pr, 0, tabs, c, prm, W)
    top_frame(W)
    return (ok, pp[0].copy(), W[W_Q:W_Q + 3].copy(), W[W_R:W_R + 3].copy(),
            W[W_O].copy())


@njit(cache=True, fastmath=FASTMATH)
def arm_poses(bi: np.ndarray, psi_i: np.ndarray, tabs: np.ndarray, chir: np.ndarray,
              prm: np.ndarray, plates_i: np.ndarray, tip_i: np.ndarray) -> None:
    """World poses of the plates and the tip of one arm (one arm of :func:`poses_many`).

    Args:
        bi: (N, 3) chords, mm.
        psi_i: (N, 3) FK angles of the solver (read only: the FK is re-solved from a copy).
        tabs: the arm's chirality tables (:class:`~origami_ros.model.layout.Arm`).
        chir: (N,) chirality row of each module.
        prm: the parameter vector (one row).
        plates_i: (N+1, 4, 4) receives each plate's bottom-face pose, base plate first.
        tip_i: (4, 4) receives the tip pose.
    """
    N = bi.shape[0]
    W = np.empty((W_ROWS, 3))
    ps = np.empty((N, 3))
    pr = np.empty((N, 3))
    Rw = np.eye(3)                    # module bottom joint frame in the world
    tw = np.zeros(3)
    tw[2] = prm[P_BASE]
    Rn = np.empty((3, 3))
    tn = np.empty(3)
    for r_ in range(4):
        for c_ in range(4):
            plates_i[0, r_, c_] = 1.0 if r_ == c_ else 0.0
    for j in range(N):
        for q in range(3):
            ps[j, q] = psi_i[j, q]
            pr[j, q] = psi_i[j, q]
    for j in range(N):
        fk_solve(bi, ps, pr, j, tabs, chir[j], prm, W)
        top_frame(W)
        for r_ in range(3):
            acc = tw[r_]
            for c_ in range(3):
                acc += Rw[r_, c_] * W[W_O, c_]
            tn[r_] = acc
            for c_ in range(3):
                acc2 = 0.0
                for m in range(3):
                    acc2 += Rw[r_, m] * W[W_R + m, c_]
                Rn[r_, c_] = acc2
        for r_ in range(3):
            for c_ in range(3):
                plates_i[j + 1, r_, c_] = Rn[r_, c_]
                Rw[r_, c_] = Rn[r_, c_]
            plates_i[j + 1, r_, 3] = tn[r_] + prm[P_PLATE] * Rn[r_, 2]
            plates_i[j + 1, 3, r_] = 0.0
            tw[r_] = tn[r_] + prm[P_STACK] * Rn[r_, 2]
        plates_i[j + 1, 3, 3] = 1.0
    for r_ in range(3):
        for c_ in range(3):
            tip_i[r_, c_] = Rn[r_, c_]
        tip_i[r_, 3] = tn[r_] + prm[P_TIP] * Rn[r_, 2]
        tip_i[3, r_] = 0.0
    tip_i[3, 3] = 1.0


@njit(cache=True, fastmath=FASTMATH, parallel=True)
def poses_many(b: np.ndarray, psi: np.ndarray, arm: Arm, plates: np.ndarray,
               tip: np.ndarray) -> None:
    """World poses of the plates and the tip of a batch of arms (:func:`arm_poses` each).

    Args:
        b: (B, N, 3) chords, mm.
        psi: (B, N, 3) FK angles of the solver (read only: the FK is re-solved from a copy).
        arm: the arm's :class:`~origami_ros.model.layout.Arm`.
        plates: (B, N+1, 4, 4) receives each plate's bottom-face pose, base plate first.
        tip: (B, 4, 4) receives the tip pose.
    """
    tabs, chir, prm = arm
    for i in prange(b.shape[0]):
        arm_poses(b[i], psi[i], tabs, chir, prm, plates[i], tip[i])
