"""Numba kernels of the forward model: module kinematics, energy and the equilibrium solver.

Everything here works on one problem (one arm) at a time in plain loops; :func:`solve_many`
runs a batch in parallel with ``prange``. The Python API is :mod:`origami_ros.model.forward`.

Unknowns and method
-------------------
The unknowns are the chords ``B`` (N x 3), as in the spec. A module's shape follows from its
three chords by the forward kinematics of the 3-3 (octahedral) Stewart platform: top joint
point ``Q_k`` is tied to ``P_k`` by the vertical link (length ``a``) and to one bottom point by
its diagonal (chord ``b``), so it lies on a circle about a bottom-triangle edge; its angle
``psi_k`` on that circle is the FK unknown, and the three equations ``|Q_i - Q_j| = l`` are
solved by Newton from the previous ``psi`` (the assembly mode connected to the rest shape is
followed by always warm-starting and by rejecting FK steps larger than ``FK_MAX_JUMP``).

Every energy term lives in a module's own frames, so the energy is separable:
``E = sum_j [ 1/2 sum_k s_k gamma(b_k)^2 + g_c(b^j) ]`` where ``g_c`` (the spherical-joint
term, chirality ``c``) depends on the module's three chords only. The VSJ term is analytic;
``g_c``'s gradient and Hessian come from a 10-point finite-difference stencil with step
``FD_H`` (truncation ~1e-12, rounding ~1e-11 relative: well below the KKT tolerance).

The tendon problem ``min E + F_l sum u`` s.t. ``sum_j b_k^j <= N b_ini - d_k + u_k`` is solved
as ``A b - u + v = c`` with ``u, v >= 0``: every tendon is in one of three modes, TAUT
(``u = v = 0``, tension = multiplier), STALL (``u > 0``, tension = F_l) or SLACK (``v > 0``,
tension 0). A primal active-set Newton method (block-diagonal Hessian, 3x3 Schur complement
for the taut tendons, modified Cholesky for indefinite blocks, ratio tests for mode changes,
projection on the chord box, backtracking on the exact merit
``Phi(b) = E(b) + F_l sum_k max(0, (A b - c)_k)``) converges in a few iterations from a
nearby equilibrium. Large displacement changes are split into increments of at most
``substep_mm`` per tendon (quasi-static continuation along the straight path).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

FD_H = 1e-4          # mm, step of the reference 10-point stencil (joint_derivs, checks only)
FD_HG = 1e-6         # mm, forward-difference step of the analytic gradient (solver Hessian)
FK_TOL = 1e-11       # mm^2, FK residual tolerance (|Q_i - Q_j|^2 - l^2)
FK_MAX_ITER = 30
STEP_TOL = 1e-4     # mm, a full Newton step below this ends the solve (see newton_equilibrium)
FK_MAX_JUMP = 0.6    # rad, an FK solve that moves psi further is treated as a branch jump

TAUT = 0
STALL = 1
SLACK = 2

# parameter vector layout (see forward.py: pack_params)
P_R, P_H, P_PHI, P_A, P_BINI, P_BMIN, P_KAPPA, P_FL, P_L = range(9)
P_SUB, P_MAXIT, P_TOLK, P_TOLF, P_BASE, P_STACK, P_TIP, P_PLATE = range(9, 17)
N_PARAMS = 17


# ---------------------------------------------------------------------------
# geometry tables for one chirality
# ---------------------------------------------------------------------------
def chirality_tables(r, h, phi, a, b_ini, l, c):
    """Constant tables of a module with chirality ``c`` (+1 CCW, -1 CW).

    Returns a float64 array ``tab`` of shape (TAB_LEN,) packed as documented in ``_unpack``.
    """
    th = 2 * np.pi * np.arange(3) / 3
    P = np.stack([r * np.cos(th), r * np.sin(th), np.zeros(3)], 1)
    R0 = np.array([[np.cos(c * phi), -np.sin(c * phi), 0], [np.sin(c * phi), np.cos(c * phi), 0], [0, 0, 1.0]])
    Qrest = (R0 @ P.T).T + np.array([0, 0, h])
    # partner bottom point and chord index of each top point
    if c > 0:
        partner = np.array([1, 2, 0])      # Q_k -- P_{k+1}, chord b_k
        chord_of = np.array([0, 1, 2])
        diag_low = np.array([1, 2, 0])     # face k diagonal: P_{k+1} -> Q_k
        diag_up = np.array([0, 1, 2])
    else:
        partner = np.array([2, 0, 1])      # Q_k -- P_{k-1}, chord b_{k-1}
        chord_of = np.array([2, 0, 1])
        diag_low = np.array([0, 1, 2])     # face k diagonal: P_k -> Q_{k+1}
        diag_up = np.array([1, 2, 0])
    z = np.array([0, 0, 1.0])
    E = np.zeros((3, 3))
    W = np.zeros((3, 3))
    psi_rest = np.zeros(3)
    for k in range(3):
        e = P[partner[k]] - P[k]
        e /= np.linalg.norm(e)
        w = np.cross(z, e)
        E[k] = e
        W[k] = w
        s = (a * a - b_ini * b_ini + l * l) / (2 * l)
        C = P[k] + s * e
        v = Qrest[k] - C
        psi_rest[k] = np.arctan2(v @ z, v @ w)
    # links: 0..2 vertical k (P_k -> Q_k), 3..5 diagonal face k
    low = np.concatenate([np.arange(3), diag_low])
    up = np.concatenate([np.arange(3), diag_up])
    U0 = Qrest[up] - P[low]
    U0 /= np.linalg.norm(U0, axis=1, keepdims=True)
    U0top = U0 @ R0           # rows: R0^T u0
    tab = np.concatenate([P.ravel(), E.ravel(), W.ravel(), psi_rest, partner.astype(float), chord_of.astype(float),
                          low.astype(float), up.astype(float), U0.ravel(), U0top.ravel()])
    return tab


@njit(cache=True, inline='always')
def _unpack(tab):
    P = tab[0:9].reshape(3, 3)
    E = tab[9:18].reshape(3, 3)
    W = tab[18:27].reshape(3, 3)
    psi_rest = tab[27:30]
    partner = tab[30:33]
    chord_of = tab[33:36]
    low = tab[36:42]
    up = tab[42:48]
    U0 = tab[48:66].reshape(6, 3)
    U0top = tab[66:84].reshape(6, 3)
    return P, E, W, psi_rest, partner, chord_of, low, up, U0, U0top


# ---------------------------------------------------------------------------
# VSJ fold term (analytic)
# ---------------------------------------------------------------------------
@njit(cache=True)
def gamma_sq_derivs(b, b_ini):
    """``gamma^2`` with ``b = b_ini cos(gamma/2)`` and its first two derivatives in ``b``.

    Written with ``theta = arccos(b / b_ini) = gamma / 2`` so that value and derivatives stay
    finite at the straight link (``b = b_ini``), where ``gamma^2 ~ 8 (1 - b / b_ini)``.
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


# ---------------------------------------------------------------------------
# module forward kinematics and spherical-joint energy
# ---------------------------------------------------------------------------
@njit(cache=True)
def _points(bm, psi, tab, a, l, Q, dQ):
    for k in range(3):
        beta = bm[int(tab[33 + k])]
        s = (a * a - beta * beta + l * l) / (2.0 * l)
        rho2 = a * a - s * s
        if rho2 <= 0.0:
            return False
        rho = math.sqrt(rho2)
        cp = math.cos(psi[k])
        sp = math.sin(psi[k])
        for i in range(3):
            C = tab[3 * k + i] + s * tab[9 + 3 * k + i]
            w = tab[18 + 3 * k + i]
            z = 1.0 if i == 2 else 0.0
            Q[k, i] = C + rho * (cp * w + sp * z)
            dQ[k, i] = rho * (-sp * w + cp * z)
    return True


@njit(cache=True)
def _fk_solve(bm, psi, r0, r1, r2, tab, a, l, Q, dQ):
    """Newton solve of the module FK in place from ``psi`` (``Q``, ``dQ`` filled at the solution).

    The solution must lie within ``FK_MAX_JUMP`` of the reference angles ``(r0, r1, r2)`` (the
    last accepted FK solution; ``psi`` may be a tangent prediction from it). Returns False (psi
    restored to its entry value) when the FK does not converge, the circles do not exist, or
    the solution jumped (another assembly mode)."""
    p0 = psi[0]
    p1 = psi[1]
    p2 = psi[2]
    ll = l * l
    for it in range(FK_MAX_ITER):
        if not _points(bm, psi, tab, a, l, Q, dQ):
            break
        d01x = Q[0, 0] - Q[1, 0]
        d01y = Q[0, 1] - Q[1, 1]
        d01z = Q[0, 2] - Q[1, 2]
        d12x = Q[1, 0] - Q[2, 0]
        d12y = Q[1, 1] - Q[2, 1]
        d12z = Q[1, 2] - Q[2, 2]
        d20x = Q[2, 0] - Q[0, 0]
        d20y = Q[2, 1] - Q[0, 1]
        d20z = Q[2, 2] - Q[0, 2]
        F0 = d01x * d01x + d01y * d01y + d01z * d01z - ll
        F1 = d12x * d12x + d12y * d12y + d12z * d12z - ll
        F2 = d20x * d20x + d20y * d20y + d20z * d20z - ll
        if max(abs(F0), abs(F1), abs(F2)) < FK_TOL:
            if (abs(psi[0] - r0) > FK_MAX_JUMP or abs(psi[1] - r1) > FK_MAX_JUMP
                    or abs(psi[2] - r2) > FK_MAX_JUMP):
                break
            return True
        # J = [[a0, -b1, 0], [0, a1, -b2], [-b0, 0, a2]]
        a0 = 2.0 * (d01x * dQ[0, 0] + d01y * dQ[0, 1] + d01z * dQ[0, 2])
        b1 = 2.0 * (d01x * dQ[1, 0] + d01y * dQ[1, 1] + d01z * dQ[1, 2])
        a1 = 2.0 * (d12x * dQ[1, 0] + d12y * dQ[1, 1] + d12z * dQ[1, 2])
        b2 = 2.0 * (d12x * dQ[2, 0] + d12y * dQ[2, 1] + d12z * dQ[2, 2])
        a2 = 2.0 * (d20x * dQ[2, 0] + d20y * dQ[2, 1] + d20z * dQ[2, 2])
        b0 = 2.0 * (d20x * dQ[0, 0] + d20y * dQ[0, 1] + d20z * dQ[0, 2])
        det = a0 * a1 * a2 - b1 * b2 * b0
        if abs(det) < 1e-300:
            break
        # inverse of J applied to F (closed form for this sparsity)
        x0 = (a1 * a2 * F0 + b1 * a2 * F1 + b1 * b2 * F2) / det
        x1 = (b2 * b0 * F0 + a0 * a2 * F1 + a0 * b2 * F2) / det
        x2 = (a1 * b0 * F0 + b1 * b0 * F1 + a0 * a1 * F2) / det
        psi[0] -= x0
        psi[1] -= x1
        psi[2] -= x2
    psi[0] = p0
    psi[1] = p1
    psi[2] = p2
    return False


@njit(cache=True)
def module_fk_work(bm, psi, tab, a, l, Q, dQ):
    """Solve the module's FK in place (``psi`` updated, ``Q`` filled); allocation-free.

    Returns False (psi restored) when the FK does not converge, the circles do not exist,
    or the solution jumped more than ``FK_MAX_JUMP`` (another assembly mode)."""
    return _fk_solve(bm, psi, psi[0], psi[1], psi[2], tab, a, l, Q, dQ)


@njit(cache=True)
def module_fk(bm, psi, tab, a, l):
    """Allocating wrapper of :func:`module_fk_work`: returns (ok, Q (3,3))."""
    Q = np.empty((3, 3))
    dQ = np.empty((3, 3))
    ok = module_fk_work(bm, psi, tab, a, l, Q, dQ)
    return ok, Q


@njit(cache=True)
def top_frame(Q):
    """Top joint frame (R (3,3) columns x,y,z; origin o (3,)) from the top joint points."""
    R = np.empty((3, 3))
    o = np.empty(3)
    _frame(Q, R, o)
    return R, o


@njit(cache=True, inline='always')
def _frame(Q, R, o):
    for i in range(3):
        o[i] = (Q[0, i] + Q[1, i] + Q[2, i]) / 3.0
    x0 = Q[0, 0] - o[0]
    x1 = Q[0, 1] - o[1]
    x2 = Q[0, 2] - o[2]
    n = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0 /= n
    x1 /= n
    x2 /= n
    u0 = Q[1, 0] - Q[0, 0]
    u1 = Q[1, 1] - Q[0, 1]
    u2 = Q[1, 2] - Q[0, 2]
    v0 = Q[2, 0] - Q[0, 0]
    v1 = Q[2, 1] - Q[0, 1]
    v2 = Q[2, 2] - Q[0, 2]
    z0 = u1 * v2 - u2 * v1
    z1 = u2 * v0 - u0 * v2
    z2 = u0 * v1 - u1 * v0
    n = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
    z0 /= n
    z1 /= n
    z2 /= n
    R[0, 0] = x0
    R[1, 0] = x1
    R[2, 0] = x2
    R[0, 1] = z1 * x2 - z2 * x1
    R[1, 1] = z2 * x0 - z0 * x2
    R[2, 1] = z0 * x1 - z1 * x0
    R[0, 2] = z0
    R[1, 2] = z1
    R[2, 2] = z2


@njit(cache=True, inline='always')
def _angle3(u0, u1, u2, v0, v1, v2):
    cx = u1 * v2 - u2 * v1
    cy = u2 * v0 - u0 * v2
    cz = u0 * v1 - u1 * v0
    return math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), u0 * v0 + u1 * v1 + u2 * v2)


@njit(cache=True)
def joint_energy_w(Q, tab, kappa, R, o):
    """Spherical-joint energy ``1/2 kappa sum sigma^2`` of a module with top points ``Q``.

    ``R`` (3,3) and ``o`` (3,) are work arrays (filled with the top frame)."""
    _frame(Q, R, o)
    acc = 0.0
    for m in range(6):
        lo = int(tab[36 + m])
        hi = int(tab[42 + m])
        u0 = Q[hi, 0] - tab[3 * lo]
        u1 = Q[hi, 1] - tab[3 * lo + 1]
        u2 = Q[hi, 2] - tab[3 * lo + 2]
        n = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        u0 /= n
        u1 /= n
        u2 /= n
        s1 = _angle3(u0, u1, u2, tab[48 + 3 * m], tab[49 + 3 * m], tab[50 + 3 * m])
        t0 = R[0, 0] * u0 + R[1, 0] * u1 + R[2, 0] * u2
        t1 = R[0, 1] * u0 + R[1, 1] * u1 + R[2, 1] * u2
        t2 = R[0, 2] * u0 + R[1, 2] * u1 + R[2, 2] * u2
        s2 = _angle3(t0, t1, t2, tab[66 + 3 * m], tab[67 + 3 * m], tab[68 + 3 * m])
        acc += s1 * s1 + s2 * s2
    return 0.5 * kappa * acc


@njit(cache=True)
def joint_energy(Q, tab, kappa):
    """Allocating wrapper of :func:`joint_energy_w`."""
    R = np.empty((3, 3))
    o = np.empty(3)
    return joint_energy_w(Q, tab, kappa, R, o)


@njit(cache=True)
def _energy_work(bm, psi, tab, a, l, kappa, W):
    """(ok, joint energy) at chords ``bm`` from FK warm start ``psi`` (updated). W: (12, 3) work."""
    Q = W[0:3]
    dQ = W[3:6]
    R = W[6:9]
    o = W[9]
    if not module_fk_work(bm, psi, tab, a, l, Q, dQ):
        return False, 0.0
    return True, joint_energy_w(Q, tab, kappa, R, o)


@njit(cache=True)
def joint_energy_at(bm, psi, tab, a, l, kappa):
    """(ok, energy) of the spherical joints at chords ``bm``, FK warm-started from ``psi`` (updated)."""
    W = np.empty((12, 3))
    return _energy_work(bm, psi, tab, a, l, kappa, W)


@njit(cache=True)
def joint_derivs(bm, psi, tab, a, l, kappa, G, H):
    """Value, gradient (into G) and Hessian (into H) of the joint term by a 10-point stencil.

    ``psi`` must already solve the FK at ``bm``. Returns (ok, value).
    """
    h = FD_H
    W = np.empty((12, 3))
    ps = np.empty(3)
    x = np.empty(3)
    fp = np.empty(3)
    fm = np.empty(3)
    for i in range(3):
        x[i] = bm[i]
        ps[i] = psi[i]
    ok, f0 = _energy_work(x, ps, tab, a, l, kappa, W)
    if not ok:
        return False, 0.0
    for i in range(3):
        for q in range(3):
            ps[q] = psi[q]
        x[i] = bm[i] + h
        ok, fp[i] = _energy_work(x, ps, tab, a, l, kappa, W)
        if not ok:
            return False, 0.0
        for q in range(3):
            ps[q] = psi[q]
        x[i] = bm[i] - h
        ok, fm[i] = _energy_work(x, ps, tab, a, l, kappa, W)
        if not ok:
            return False, 0.0
        x[i] = bm[i]
        G[i] = (fp[i] - fm[i]) / (2 * h)
        H[i, i] = (fp[i] - 2 * f0 + fm[i]) / (h * h)
    for i in range(3):
        for j in range(i + 1, 3):
            for q in range(3):
                ps[q] = psi[q]
            x[i] = bm[i] + h
            x[j] = bm[j] + h
            ok, fpp = _energy_work(x, ps, tab, a, l, kappa, W)
            if not ok:
                return False, 0.0
            for q in range(3):
                ps[q] = psi[q]
            x[i] = bm[i] - h
            x[j] = bm[j] - h
            ok, fmm = _energy_work(x, ps, tab, a, l, kappa, W)
            if not ok:
                return False, 0.0
            x[i] = bm[i]
            x[j] = bm[j]
            # (f(+,+) + f(-,-) - f(+i) - f(-i) - f(+j) - f(-j) + 2 f0) / (2 h^2)
            H[i, j] = (fpp + fmm - fp[i] - fm[i] - fp[j] - fm[j] + 2 * f0) / (2 * h * h)
            H[j, i] = H[i, j]
    return True, f0


# ---------------------------------------------------------------------------
# spherical-joint term with its analytic gradient (used by the solver)
# ---------------------------------------------------------------------------
@njit(cache=True, inline='always')
def _theta_over_sin(sn, th):
    """``theta / sin(theta)`` from ``sin(theta)`` and ``theta`` (series near 0)."""
    if sn < 1e-4:
        t2 = th * th
        return 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0
    return th / sn


@njit(cache=True)
def module_eval(bm, psi, psi_ref, tab, a, l, kappa, grad, G, Dp, W):
    """FK, joint energy and (``grad``) its analytic gradient of one module.

    The FK is solved in place from ``psi`` (a warm start or tangent prediction) and must stay
    within ``FK_MAX_JUMP`` of ``psi_ref`` (3,). With ``grad``, ``G`` (3,) receives d g_c / d b
    and ``Dp`` (3, 3) the FK sensitivity ``d psi_k / d b_j`` (for tangent predictions).
    ``W`` is a (16, 3) work array. Returns (ok, energy).

    Gradient: the top joint point ``Q_k = P_k + s(beta) e_k + rho(beta) (cos psi_k w_k + sin psi_k z)``
    depends on its own chord ``beta_k = b_{chord_of[k]}`` and angle ``psi_k``; the FK residuals
    ``F(psi, beta) = 0`` give ``d psi / d beta = -F_psi^-1 F_beta`` (same cyclic sparsity as the
    FK Newton matrix, closed-form inverse). Any such variation moves the top plate rigidly, so
    the top frame turns by the twist ``w = (2 / (3 r^2)) (I - z z^T / 2) sum_k r_k x dQ_k``
    (``r_k = Q_k - o``, equilateral triangle of circumradius ``r = l / sqrt 3``), and an upper-end
    rest direction ``c = R c_top`` moves by ``w x c``. For a unit direction ``y`` and link vector
    ``n``, ``d(theta^2 / 2) / dn = -(theta / sin theta) (y - (y.n^) n^) / |n|`` (finite at
    theta = 0). Collecting the link terms per top point (``Gam_k``) and the frame term as a torque
    ``tau = sum c x d/dc`` gives the force ``f_k = Gam_k + (M^-1 tau) x r_k`` on ``Q_k`` and
    ``dg/dbeta_j = kappa (f_j . dQ_j/dbeta_j + sum_k (f_k . dQ_k/dpsi_k) dpsi_k/dbeta_j)``.
    """
    Q = W[0:3]
    dQ = W[3:6]
    R = W[6:9]
    C = W[9:12]        # dQ_k / dbeta_k at fixed psi
    Gam = W[12:15]     # d E / d Q_k (link terms)
    o = W[15]
    if not _fk_solve(bm, psi, psi_ref[0], psi_ref[1], psi_ref[2], tab, a, l, Q, dQ):
        return False, 0.0
    _frame(Q, R, o)
    if grad:
        for k in range(3):
            for i in range(3):
                Gam[k, i] = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    acc = 0.0
    for m in range(6):
        lo = int(tab[36 + m])
        hi = int(tab[42 + m])
        n0 = Q[hi, 0] - tab[3 * lo]
        n1 = Q[hi, 1] - tab[3 * lo + 1]
        n2 = Q[hi, 2] - tab[3 * lo + 2]
        nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        u0 = n0 / nn
        u1 = n1 / nn
        u2 = n2 / nn
        # lower end: angle to the rest direction in the bottom frame
        y0 = tab[48 + 3 * m]
        y1 = tab[49 + 3 * m]
        y2 = tab[50 + 3 * m]
        cx = u1 * y2 - u2 * y1
        cy = u2 * y0 - u0 * y2
        cz = u0 * y1 - u1 * y0
        sn1 = math.sqrt(cx * cx + cy * cy + cz * cz)
        cs1 = u0 * y0 + u1 * y1 + u2 * y2
        th1 = math.atan2(sn1, cs1)
        # upper end: angle to the rest direction carried by the top frame, c = R c_top
        q0 = tab[66 + 3 * m]
        q1 = tab[67 + 3 * m]
        q2 = tab[68 + 3 * m]
        c0 = R[0, 0] * q0 + R[0, 1] * q1 + R[0, 2] * q2
        c1 = R[1, 0] * q0 + R[1, 1] * q1 + R[1, 2] * q2
        c2 = R[2, 0] * q0 + R[2, 1] * q1 + R[2, 2] * q2
        ex = u1 * c2 - u2 * c1
        ey = u2 * c0 - u0 * c2
        ez = u0 * c1 - u1 * c0
        sn2 = math.sqrt(ex * ex + ey * ey + ez * ez)
        cs2 = u0 * c0 + u1 * c1 + u2 * c2
        th2 = math.atan2(sn2, cs2)
        acc += th1 * th1 + th2 * th2
        if grad:
            f1 = _theta_over_sin(sn1, th1) / nn
            f2 = _theta_over_sin(sn2, th2)
            g2 = f2 / nn
            Gam[hi, 0] -= f1 * (y0 - cs1 * u0) + g2 * (c0 - cs2 * u0)
            Gam[hi, 1] -= f1 * (y1 - cs1 * u1) + g2 * (c1 - cs2 * u1)
            Gam[hi, 2] -= f1 * (y2 - cs1 * u2) + g2 * (c2 - cs2 * u2)
            # c x d(theta2^2/2)/dc = -f2 c x u^  (= +f2 u^ x c)
            tx += f2 * ex
            ty += f2 * ey
            tz += f2 * ez
    energy = 0.5 * kappa * acc
    if not grad:
        return True, energy
    # twist of the top frame: w = M^-1 sum r_k x dQ_k, M^-1 = (2 / (3 r^2)) (I - z z^T / 2)
    zx = R[0, 2]
    zy = R[1, 2]
    zz = R[2, 2]
    sc = 2.0 / (l * l)            # 2 / (3 r^2) with r^2 = l^2 / 3
    tdz = 0.5 * (tx * zx + ty * zy + tz * zz)
    tx = sc * (tx - tdz * zx)
    ty = sc * (ty - tdz * zy)
    tz = sc * (tz - tdz * zz)
    ll = l * l
    # forces f_k = Gam_k + tau' x r_k (stored in Gam); chord sensitivities C_k
    phi0 = 0.0
    phi1 = 0.0
    phi2 = 0.0
    ps0 = 0.0
    ps1 = 0.0
    ps2 = 0.0
    for k in range(3):
        rx = Q[k, 0] - o[0]
        ry = Q[k, 1] - o[1]
        rz = Q[k, 2] - o[2]
        Gam[k, 0] += ty * rz - tz * ry
        Gam[k, 1] += tz * rx - tx * rz
        Gam[k, 2] += tx * ry - ty * rx
        beta = bm[int(tab[33 + k])]
        s = (a * a - beta * beta + ll) / (2.0 * l)
        rho = math.sqrt(a * a - s * s)
        ds = -beta / l
        drr = -s * ds / (rho * rho)          # (d rho / d beta) / rho
        pc = 0.0
        pq = 0.0
        for i in range(3):
            ci = ds * tab[9 + 3 * k + i] + drr * (Q[k, i] - tab[3 * k + i] - s * tab[9 + 3 * k + i])
            C[k, i] = ci
            pc += Gam[k, i] * ci
            pq += Gam[k, i] * dQ[k, i]
        if k == 0:
            phi0 = pq
            ps0 = pc
        elif k == 1:
            phi1 = pq
            ps1 = pc
        else:
            phi2 = pq
            ps2 = pc
    # F_psi = [[a0, -b1, 0], [0, a1, -b2], [-b0, 0, a2]], F_beta the same with C for dQ
    d01x = Q[0, 0] - Q[1, 0]
    d01y = Q[0, 1] - Q[1, 1]
    d01z = Q[0, 2] - Q[1, 2]
    d12x = Q[1, 0] - Q[2, 0]
    d12y = Q[1, 1] - Q[2, 1]
    d12z = Q[1, 2] - Q[2, 2]
    d20x = Q[2, 0] - Q[0, 0]
    d20y = Q[2, 1] - Q[0, 1]
    d20z = Q[2, 2] - Q[0, 2]
    a0 = d01x * dQ[0, 0] + d01y * dQ[0, 1] + d01z * dQ[0, 2]
    b1 = d01x * dQ[1, 0] + d01y * dQ[1, 1] + d01z * dQ[1, 2]
    a1 = d12x * dQ[1, 0] + d12y * dQ[1, 1] + d12z * dQ[1, 2]
    b2 = d12x * dQ[2, 0] + d12y * dQ[2, 1] + d12z * dQ[2, 2]
    a2 = d20x * dQ[2, 0] + d20y * dQ[2, 1] + d20z * dQ[2, 2]
    b0 = d20x * dQ[0, 0] + d20y * dQ[0, 1] + d20z * dQ[0, 2]
    A0 = d01x * C[0, 0] + d01y * C[0, 1] + d01z * C[0, 2]
    B1 = d01x * C[1, 0] + d01y * C[1, 1] + d01z * C[1, 2]
    A1 = d12x * C[1, 0] + d12y * C[1, 1] + d12z * C[1, 2]
    B2 = d12x * C[2, 0] + d12y * C[2, 1] + d12z * C[2, 2]
    A2 = d20x * C[2, 0] + d20y * C[2, 1] + d20z * C[2, 2]
    B0 = d20x * C[0, 0] + d20y * C[0, 1] + d20z * C[0, 2]
    det = a0 * a1 * a2 - b1 * b2 * b0
    if abs(det) < 1e-300:
        return False, 0.0
    inv = 1.0 / det
    # J^-1 (the common factor 2 of F_psi and F_beta cancels)
    j00 = a1 * a2 * inv
    j01 = b1 * a2 * inv
    j02 = b1 * b2 * inv
    j10 = b2 * b0 * inv
    j11 = a0 * a2 * inv
    j12 = a0 * b2 * inv
    j20 = a1 * b0 * inv
    j21 = b1 * b0 * inv
    j22 = a0 * a1 * inv
    # Dpsi = -J^-1 F_beta, F_beta = [[A0, -B1, 0], [0, A1, -B2], [-B0, 0, A2]] (columns: beta_0..2)
    e00 = -(j00 * A0 - j02 * B0)
    e01 = -(-j00 * B1 + j01 * A1)
    e02 = -(-j01 * B2 + j02 * A2)
    e10 = -(j10 * A0 - j12 * B0)
    e11 = -(-j10 * B1 + j11 * A1)
    e12 = -(-j11 * B2 + j12 * A2)
    e20 = -(j20 * A0 - j22 * B0)
    e21 = -(-j20 * B1 + j21 * A1)
    e22 = -(-j21 * B2 + j22 * A2)
    c0 = int(tab[33])
    c1 = int(tab[34])
    c2 = int(tab[35])
    G[c0] = kappa * (ps0 + phi0 * e00 + phi1 * e10 + phi2 * e20)
    G[c1] = kappa * (ps1 + phi0 * e01 + phi1 * e11 + phi2 * e21)
    G[c2] = kappa * (ps2 + phi0 * e02 + phi1 * e12 + phi2 * e22)
    Dp[0, c0] = e00
    Dp[0, c1] = e01
    Dp[0, c2] = e02
    Dp[1, c0] = e10
    Dp[1, c1] = e11
    Dp[1, c2] = e12
    Dp[2, c0] = e20
    Dp[2, c1] = e21
    Dp[2, c2] = e22
    return True, energy


@njit(cache=True)
def module_hessian(bm, psi, tab, a, l, kappa, G, Dp, H, W, x, ps, Gx, Dpx):
    """Hessian of the joint term (into ``H``, symmetric) by forward differences of the analytic
    gradient with step ``FD_HG``, from the solved state (bm, psi) with its gradient ``G`` and FK
    sensitivity ``Dp``. Each stencil point's FK starts from the tangent prediction
    ``psi + h Dp[:, j]`` (error O(h^2)), so one Newton iteration solves it to rounding.
    Truncation ~FD_HG |g'''|, rounding ~1e-16 |G| / FD_HG: ~1e-7 relative. Work: W (16, 3),
    x, ps (3,), Gx (3,), Dpx (3, 3). Returns ok."""
    h = FD_HG
    for j in range(3):
        for i in range(3):
            x[i] = bm[i]
            ps[i] = psi[i] + h * Dp[i, j]
        x[j] = bm[j] + h
        ok, e = module_eval(x, ps, psi, tab, a, l, kappa, True, Gx, Dpx, W)
        if not ok:
            return False
        for i in range(3):
            H[i, j] = (Gx[i] - G[i]) / h
    for i in range(3):
        for j in range(i + 1, 3):
            v = 0.5 * (H[i, j] + H[j, i])
            H[i, j] = v
            H[j, i] = v
    return True


# ---------------------------------------------------------------------------
# whole-arm energy and merit
# ---------------------------------------------------------------------------
@njit(cache=True)
def arm_energy(b, psi, s, tabs, chir, prm):
    """(ok, total energy) of the arm at chords ``b`` (N,3); ``psi`` (N,3) updated by the FK."""
    a = prm[P_A]
    l = prm[P_L]
    kappa = prm[P_KAPPA]
    b_ini = prm[P_BINI]
    tot = 0.0
    for j in range(b.shape[0]):
        ok, e = joint_energy_at(b[j], psi[j], tabs[chir[j]], a, l, kappa)
        if not ok:
            return False, 0.0
        tot += e
        for k in range(3):
            g2, d1, d2 = gamma_sq_derivs(b[j, k], b_ini)
            tot += 0.5 * s[j, k] * g2
    return True, tot


@njit(cache=True)
def _merit(energy, b, cvec, Fl):
    m = energy
    for k in range(3):
        r = -cvec[k]
        for j in range(b.shape[0]):
            r += b[j, k]
        if r > 0:
            m += Fl * r
    return m


@njit(cache=True)
def _chol_solve_shift(Hm, rhs_cols, ncols, out, L, y):
    """Solve (Hm + delta I) X = rhs for a 3x3 symmetric Hm, with the smallest delta in
    {0, 1e-8, 1e-7, ...} x scale that makes it positive definite (modified Cholesky).
    ``L`` (3, 3) and ``y`` (3,) are work arrays."""
    scale = max(abs(Hm[0, 0]), abs(Hm[1, 1]), abs(Hm[2, 2]), 1e-12)
    delta = 0.0
    for attempt in range(20):
        ok = True
        for i in range(3):
            for j in range(i + 1):
                sacc = Hm[i, j] + (delta if i == j else 0.0)
                for k in range(j):
                    sacc -= L[i, k] * L[j, k]
                if i == j:
                    if sacc <= 1e-14 * scale:
                        ok = False
                        break
                    L[i, i] = math.sqrt(sacc)
                else:
                    L[i, j] = sacc / L[j, j]
            if not ok:
                break
        if ok:
            break
        delta = scale * (1e-8 * 10.0 ** attempt)
    for c in range(ncols):
        for i in range(3):
            sacc = rhs_cols[i, c]
            for k in range(i):
                sacc -= L[i, k] * y[k]
            y[i] = sacc / L[i, i]
        for i in range(2, -1, -1):
            sacc = y[i]
            for k in range(i + 1, 3):
                sacc -= L[k, i] * out[k, c]
            out[i, c] = sacc / L[i, i]
    return delta


@njit(cache=True)
def _small_solve(M, rhs, idx, n, out, A):
    """Solve M[idx,idx] x = rhs[idx] for n <= 3 selected rows (Gaussian elimination).
    ``A`` is a (3, 4) work array. Returns False when singular."""
    for p in range(n):
        for q in range(n):
            A[p, q] = M[idx[p], idx[q]]
        A[p, 3] = rhs[idx[p]]
    for c in range(n):
        piv = c
        for p in range(c + 1, n):
            if abs(A[p, c]) > abs(A[piv, c]):
                piv = p
        if abs(A[piv, c]) < 1e-300:
            return False
        if piv != c:
            for q in range(4):
                tmp = A[c, q]
                A[c, q] = A[piv, q]
                A[piv, q] = tmp
        for p in range(c + 1, n):
            f = A[p, c] / A[c, c]
            for q in range(c, 4):
                A[p, q] -= f * A[c, q]
    for c in range(n - 1, -1, -1):
        sacc = A[c, 3]
        for q in range(c + 1, n):
            sacc -= A[c, q] * out[idx[q]]
        out[idx[c]] = sacc / A[c, c]
    return True


@njit(cache=True)
def _active_set(b, G, H, r, T, mode, Tn, free, Hinv_rhs, prm, stats, ws, iw):
    """Tendon modes, chord activity and multipliers for the Newton model (G, H) at ``b``.

    A few passes until the modes are consistent; ``T`` receives the (clamped) multipliers,
    ``mode`` and ``free`` are updated, ``Hinv_rhs[j]`` = H_F^-1 [G_F, e_1, e_2, e_3] of the final
    pass. Returns (ok, consistent): ok False when the Schur complement is singular.
    ``ws`` (21, 4) and ``iw`` (6,) int are work arrays."""
    N = b.shape[0]
    b_ini = prm[P_BINI]
    b_min = prm[P_BMIN]
    Fl = prm[P_FL]
    tolk = prm[P_TOLK]
    tolf = prm[P_TOLF]
    bnd_eps = 1e-12 * b_ini
    X = ws[0:3]
    Hm = ws[3:6, 0:3]
    rhs = ws[6:9]
    M = ws[9:12, 0:3]
    L = ws[12:15, 0:3]
    A = ws[15:18]
    qv = ws[18, 0:3]
    rhs3 = ws[19, 0:3]
    y = ws[20, 0:3]
    nfree = iw[0:3]
    idx = iw[3:6]
    for k in range(3):
        Tn[k] = T[k]
    consistent = False
    for apass in range(8):
        stats[1] += 1
        for k in range(3):
            if mode[k] == STALL:
                Tn[k] = Fl
            elif mode[k] == SLACK:
                Tn[k] = 0.0
        changed = False
        # chord activity from the current tension estimate
        for j in range(N):
            for k in range(3):
                gt = G[j, k] + Tn[k]
                at_up = b[j, k] >= b_ini - bnd_eps
                at_lo = b[j, k] <= b_min + bnd_eps
                free[j, k] = not ((at_up and gt < 0.0) or (at_lo and gt > 0.0))
        # per-module Newton solves: H_F^{-1} [G_F, e_1, e_2, e_3]
        for j in range(N):
            for p in range(3):
                for q in range(3):
                    Hm[p, q] = H[j, p, q] if (free[j, p] and free[j, q]) else 0.0
                if not free[j, p]:
                    Hm[p, p] = 1.0
                rhs[p, 0] = G[j, p] if free[j, p] else 0.0
                for q in range(3):
                    rhs[p, 1 + q] = 1.0 if (free[j, p] and p == q) else 0.0
            _chol_solve_shift(Hm, rhs, 4, X, L, y)
            for p in range(3):
                for q in range(4):
                    Hinv_rhs[j, p, q] = X[p, q]
        # Schur complement M = A H^-1 A^T (diagonal in face blocks per module, summed), q = A H^-1 G
        for k in range(3):
            nfree[k] = 0
            qv[k] = 0.0
            for m2 in range(3):
                M[k, m2] = 0.0
        for j in range(N):
            for k in range(3):
                if free[j, k]:
                    nfree[k] += 1
                qv[k] += Hinv_rhs[j, k, 0]
                for m2 in range(3):
                    M[k, m2] += Hinv_rhs[j, k, 1 + m2]
        # taut tendons: M_tt T_t = r_t - q_t - M_tf T_f
        nt = 0
        for k in range(3):
            if mode[k] == TAUT and nfree[k] > 0:
                idx[nt] = k
                nt += 1
        for k in range(3):
            rhs3[k] = r[k] - qv[k]
            for m2 in range(3):
                if not (mode[m2] == TAUT and nfree[m2] > 0):
                    rhs3[k] -= M[k, m2] * Tn[m2]
        if nt > 0:
            if not _small_solve(M, rhs3, idx, nt, Tn, A):
                return False, False
        # taut tendons without free chords: smallest consistent tension
        for k in range(3):
            if mode[k] == TAUT and nfree[k] == 0:
                lo_t = 0.0
                up_t = 1e300
                for j in range(N):
                    if b[j, k] <= b_min + bnd_eps:
                        lo_t = max(lo_t, -G[j, k])
                    else:
                        up_t = min(up_t, -G[j, k])
                if r[k] > tolf:
                    # chords too long: pull until the first straight chord starts to fold
                    Tn[k] = max(lo_t, up_t)
                else:
                    Tn[k] = lo_t
                if Tn[k] > Fl:
                    mode[k] = STALL
                    Tn[k] = Fl
                    changed = True
        # mode changes from the multipliers
        for k in range(3):
            if mode[k] == TAUT:
                if Tn[k] > Fl + tolk:
                    mode[k] = STALL
                    changed = True
                elif Tn[k] < -tolk:
                    mode[k] = SLACK
                    changed = True
        # chords whose activity flips with the new tension
        for j in range(N):
            for k in range(3):
                gt = G[j, k] + Tn[k]
                at_up = b[j, k] >= b_ini - bnd_eps
                at_lo = b[j, k] <= b_min + bnd_eps
                fr = not ((at_up and gt < 0.0) or (at_lo and gt > 0.0))
                if fr != free[j, k]:
                    changed = True
        if not changed:
            consistent = True
            break
    for k in range(3):
        if mode[k] == TAUT:
            Tn[k] = min(max(Tn[k], 0.0), Fl)
        T[k] = Tn[k]
    return True, consistent


@njit(cache=True)
def _kkt(G, r, T, mode, free):
    """(stationarity, feasibility) residuals: max |G + T| over free chords; tendon constraints."""
    N = G.shape[0]
    stat = 0.0
    for j in range(N):
        for k in range(3):
            if free[j, k]:
                stat = max(stat, abs(G[j, k] + T[k]))
    feas = 0.0
    for k in range(3):
        if mode[k] == TAUT:
            feas = max(feas, abs(r[k]))
        elif mode[k] == STALL:
            feas = max(feas, -r[k])
        else:
            feas = max(feas, r[k])
    return stat, feas


# ---------------------------------------------------------------------------
# equilibrium at one displacement (active-set Newton)
# ---------------------------------------------------------------------------
@njit(cache=True)
def newton_equilibrium(b, psi, T, mode, s, d, tabs, chir, prm, max_iter, stats):
    """Equilibrium at displacements ``d`` from the nearby state (b, psi, T, mode), in place.

    Every iterate carries the analytic gradient of the energy (computed with the FK, also at
    line-search trials). The KKT conditions are checked at every iterate: first with the
    Hessian of the previous iterate (any multipliers that pass the test certify first-order
    optimality; at an optimum they do not depend on the Hessian used), and only if that test
    fails is the Hessian evaluated at the iterate, the active set recomputed from the modes
    the iterate started with, the test repeated and a Newton step taken.

    Returns (converged, iterations, energy).
    """
    N = b.shape[0]
    a = prm[P_A]
    l = prm[P_L]
    kappa = prm[P_KAPPA]
    b_ini = prm[P_BINI]
    b_min = prm[P_BMIN]
    Fl = prm[P_FL]
    tolk = prm[P_TOLK]
    tolf = prm[P_TOLF]
    cvec = np.empty(3)
    for k in range(3):
        cvec[k] = N * b_ini - d[k]
    G = np.zeros((N, 3))           # total gradient at b
    H = np.zeros((N, 3, 3))        # total Hessian (at b, or at the previous iterate)
    Gj = np.zeros((N, 3))          # joint-term gradient at b
    Ej = np.zeros(N)               # joint-term energy at b
    Dp = np.zeros((N, 3, 3))       # FK sensitivity d psi / d b at b
    Gt = np.zeros((N, 3))          # the same at the line-search trial
    Et = np.zeros(N)
    Dpt = np.zeros((N, 3, 3))
    Hj = np.zeros((3, 3))
    free = np.zeros((N, 3), dtype=np.bool_)
    Hinv_rhs = np.zeros((N, 3, 4))
    step = np.zeros((N, 3))
    bt = np.zeros((N, 3))
    psit = np.zeros((N, 3))
    Tn = np.zeros(3)
    T0 = np.zeros(3)
    mode0 = np.zeros(3, dtype=np.int64)
    r = np.zeros(3)
    W = np.zeros((16, 3))
    ws = np.zeros((21, 4))
    iw = np.zeros(6, dtype=np.int64)
    x3 = np.zeros(3)
    p3 = np.zeros(3)
    g3 = np.zeros(3)
    d33 = np.zeros((3, 3))
    ref = np.zeros(3)
    # make the state consistent: FK, energy and gradient at the start
    for j in range(N):
        for k in range(3):
            ref[k] = psi[j, k]
        ok, Ej[j] = module_eval(b[j], psi[j], ref, tabs[chir[j]], a, l, kappa, True, Gj[j], Dp[j], W)
        if not ok:
            return False, 0, 0.0
    have_H = False
    energy = 0.0
    for it in range(max_iter):
        # ---- gradient (already known at this iterate) --------------------------
        energy = 0.0
        for j in range(N):
            energy += Ej[j]
            for k in range(3):
                g2, d1, d2 = gamma_sq_derivs(b[j, k], b_ini)
                energy += 0.5 * s[j, k] * g2
                G[j, k] = Gj[j, k] + 0.5 * s[j, k] * d1
        for k in range(3):
            r[k] = -cvec[k]
            for j in range(N):
                r[k] += b[j, k]
        # ---- KKT check with the previous iterate's Hessian ---------------------------
        if have_H:
            for k in range(3):
                T0[k] = T[k]
                mode0[k] = mode[k]
            ok, consistent = _active_set(b, G, H, r, T, mode, Tn, free, Hinv_rhs, prm, stats, ws, iw)
            if ok and consistent:
                stat, feas = _kkt(G, r, T, mode, free)
                if stat <= tolk and feas <= tolf:
                    return True, it, energy
            for k in range(3):
                T[k] = T0[k]
                mode[k] = mode0[k]
        # ---- Hessian at this iterate -------------------------------------------------
        for j in range(N):
            if not module_hessian(b[j], psi[j], tabs[chir[j]], a, l, kappa, Gj[j], Dp[j], Hj, W, x3, p3, g3, d33):
                return False, it, energy
            for k in range(3):
                g2, d1, d2 = gamma_sq_derivs(b[j, k], b_ini)
                for q in range(3):
                    H[j, k, q] = Hj[k, q]
                H[j, k, k] += 0.5 * s[j, k] * d2
        have_H = True
        # ---- active set / tendon modes, KKT check --------------------------------------
        ok, converged_pass = _active_set(b, G, H, r, T, mode, Tn, free, Hinv_rhs, prm, stats, ws, iw)
        if not ok:
            return False, it, energy
        stat, feas = _kkt(G, r, T, mode, free)
        if converged_pass and stat <= tolk and feas <= tolf:
            return True, it, energy
        # ---- Newton step ---------------------------------------------------------
        for j in range(N):
            for p in range(3):
                if free[j, p]:
                    acc = Hinv_rhs[j, p, 0]
                    for q in range(3):
                        acc += Hinv_rhs[j, p, 1 + q] * T[q]
                    step[j, p] = -acc
                else:
                    step[j, p] = 0.0
        # ratio test: a STALL/SLACK tendon whose residual would cross zero becomes TAUT
        alpha_max = 1.0
        hit = -1
        for k in range(3):
            if mode[k] == TAUT:
                continue
            dr = 0.0
            for j in range(N):
                dr += step[j, k]
            if mode[k] == STALL and r[k] + dr < 0.0 and dr < 0.0:
                al = max(r[k], 0.0) / (-dr)
                if al < alpha_max:
                    alpha_max = al
                    hit = k
            elif mode[k] == SLACK and r[k] + dr > 0.0 and dr > 0.0:
                al = max(-r[k], 0.0) / dr
                if al < alpha_max:
                    alpha_max = al
                    hit = k
        # backtracking on the exact merit; trial FK from the tangent prediction
        m0 = _merit(energy, b, cvec, Fl)
        alpha = alpha_max
        accepted = False
        et = 0.0
        for ls in range(30):
            stats[0] += 1
            for j in range(N):
                for k in range(3):
                    v = b[j, k] + alpha * step[j, k]
                    bt[j, k] = min(max(v, b_min), b_ini)
            ok = True
            et = 0.0
            for j in range(N):
                for k in range(3):
                    acc = psi[j, k]
                    for q in range(3):
                        acc += Dp[j, k, q] * (bt[j, q] - b[j, q])
                    psit[j, k] = acc
                ok, e = module_eval(bt[j], psit[j], psi[j], tabs[chir[j]], a, l, kappa, True, Gt[j], Dpt[j], W)
                if not ok:
                    break
                Et[j] = e
                et += e
                for k in range(3):
                    g2, d1, d2 = gamma_sq_derivs(bt[j, k], b_ini)
                    et += 0.5 * s[j, k] * g2
            if ok and _merit(et, bt, cvec, Fl) <= m0 + 1e-12 * (1.0 + abs(m0)):
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            return False, it, energy
        for j in range(N):
            Ej[j] = Et[j]
            for k in range(3):
                b[j, k] = bt[j, k]
                psi[j, k] = psit[j, k]
                Gj[j, k] = Gt[j, k]
                for q in range(3):
                    Dp[j, k, q] = Dpt[j, k, q]
        if hit >= 0 and alpha == alpha_max:
            mode[hit] = TAUT
        # residual-driven mode fixes after the step
        for k in range(3):
            rr = -cvec[k]
            for j in range(N):
                rr += b[j, k]
            if mode[k] == STALL and rr < -tolf:
                mode[k] = TAUT
            elif mode[k] == SLACK and rr > tolf:
                mode[k] = TAUT
    return False, max_iter, energy


@njit(cache=True)
def solve_one(b, psi, T, mode, d_from, d_to, s, tabs, chir, prm, stats):
    """Quasi-static continuation from the state at ``d_from`` to ``d_to`` (state updated in place).

    The straight path of displacements is cut into increments of at most ``substep_mm`` per
    tendon; an increment whose Newton solve fails is retried in halves (down to 1/64 of it)
    from the last converged state, so the branch is followed rather than jumped.
    Returns (converged, total iterations, energy).
    """
    sub = prm[P_SUB]
    max_iter = int(prm[P_MAXIT])
    span = 0.0
    for k in range(3):
        span = max(span, abs(d_to[k] - d_from[k]))
    n = max(1, int(math.ceil(span / sub - 1e-9)))
    dt_max = 1.0 / n
    dt_min = dt_max / 64.0
    d = np.empty(3)
    b_s = b.copy()
    psi_s = psi.copy()
    T_s = T.copy()
    mode_s = mode.copy()
    total = 0
    energy = 0.0
    t = 0.0
    dt = dt_max
    while t < 1.0 - 1e-12:
        t_try = min(1.0, t + dt)
        for k in range(3):
            d[k] = d_from[k] + t_try * (d_to[k] - d_from[k])
        b_s[:] = b
        psi_s[:] = psi
        T_s[:] = T
        mode_s[:] = mode
        ok, its, e = newton_equilibrium(b, psi, T, mode, s, d, tabs, chir, prm, max_iter, stats)
        total += its
        if ok:
            t = t_try
            energy = e
            dt = min(dt * 2.0, dt_max)
        else:
            b[:] = b_s
            psi[:] = psi_s
            T[:] = T_s
            mode[:] = mode_s
            dt *= 0.5
            if dt < dt_min:
                return False, total, energy
    return True, total, energy


@njit(cache=True, parallel=True)
def solve_many(b, psi, T, mode, d_from, d_to, s, tabs, chir, prm, conv, iters, energy, stats):
    """Batched :func:`solve_one` over the leading axis, in parallel.

    ``stats`` (B, 2) counts line-search trials and active-set passes (diagnostics)."""
    for i in prange(b.shape[0]):
        c, it, e = solve_one(b[i], psi[i], T[i], mode[i], d_from[i], d_to[i], s[i], tabs, chir, prm, stats[i])
        conv[i] = c
        iters[i] = it
        energy[i] = e


@njit(cache=True, parallel=True)
def poses_many(b, psi, tabs, chir, prm, plates, tip):
    """Plate poses (B, N+1, 4, 4) and tip pose (B, 4, 4) in the world frame."""
    a = prm[P_A]
    l = prm[P_L]
    N = b.shape[1]
    for i in prange(b.shape[0]):
        W = np.empty((12, 3))
        ps = np.empty(3)
        Rw = np.eye(3)                    # module bottom joint frame in the world
        tw = np.zeros(3)
        tw[2] = prm[P_BASE]
        Rn = np.empty((3, 3))
        tn = np.empty(3)
        for r_ in range(4):
            for c_ in range(4):
                plates[i, 0, r_, c_] = 1.0 if r_ == c_ else 0.0
        for j in range(N):
            for q in range(3):
                ps[q] = psi[i, j, q]
            Q = W[0:3]
            dQ = W[3:6]
            R = W[6:9]
            o = W[9]
            module_fk_work(b[i, j], ps, tabs[chir[j]], a, l, Q, dQ)
            _frame(Q, R, o)
            for r_ in range(3):
                acc = tw[r_]
                for c_ in range(3):
                    acc += Rw[r_, c_] * o[c_]
                tn[r_] = acc
                for c_ in range(3):
                    acc2 = 0.0
                    for m in range(3):
                        acc2 += Rw[r_, m] * R[m, c_]
                    Rn[r_, c_] = acc2
            for r_ in range(3):
                for c_ in range(3):
                    plates[i, j + 1, r_, c_] = Rn[r_, c_]
                    Rw[r_, c_] = Rn[r_, c_]
                plates[i, j + 1, r_, 3] = tn[r_] + prm[P_PLATE] * Rn[r_, 2]
                plates[i, j + 1, 3, r_] = 0.0
                tw[r_] = tn[r_] + prm[P_STACK] * Rn[r_, 2]
            plates[i, j + 1, 3, 3] = 1.0
        for r_ in range(3):
            for c_ in range(3):
                tip[i, r_, c_] = Rn[r_, c_]
            tip[i, r_, 3] = tn[r_] + prm[P_TIP] * Rn[r_, 2]
            tip[i, 3, r_] = 0.0
        tip[i, 3, 3] = 1.0
