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
term, chirality ``c``) depends on the module's three chords only. The VSJ term is analytic.
``g_c``'s gradient is analytic too (:func:`module_eval`): the FK sensitivity
``d psi / d b = -F_psi^-1 F_b`` comes from the same closed-form 3x3 inverse as the FK Newton
step, the top plate's variations are rigid twists, and ``d(theta^2/2)/dn`` of every joint angle
is ``-(theta / sin theta)`` times the perpendicular part of the rest direction (finite at
theta = 0). Its Hessian is exact as well (:func:`module_hessian_ad`): forward-mode
differentiation of the gradient formula along the three chord directions, at the cost of
about one more gradient evaluation and no extra FK solve. Both agree with the previous
10-point finite-difference stencil (:func:`joint_derivs`, step ``FD_H``, kept for checks) to
its own accuracy, ~1e-9 relative for the gradient and ~1e-4 for the Hessian (the AD Hessian
agrees with central differences of the analytic gradient to ~3e-9).

The tendon problem ``min E + F_l sum u`` s.t. ``sum_j b_k^j <= N b_ini - d_k + u_k`` is solved
as ``A b - u + v = c`` with ``u, v >= 0``: every tendon is in one of three modes, TAUT
(``u = v = 0``, tension = multiplier), STALL (``u > 0``, tension = F_l) or SLACK (``v > 0``,
tension 0). A primal active-set Newton method (block-diagonal Hessian, 3x3 Schur complement
for the taut tendons, modified Cholesky for indefinite blocks, ratio tests for mode changes,
projection on the chord box, backtracking on the exact merit
``Phi(b) = E(b) + F_l sum_k max(0, (A b - c)_k)``) converges in a few iterations from a
nearby equilibrium. Large displacement changes are split into increments of at most
``substep_mm`` per tendon (quasi-static continuation along the straight path).

Cost per Newton iteration (see :func:`newton_equilibrium`): every iterate, line-search trials
included, gets FK + energy + gradient in one pass, its FK warm-started from the tangent
prediction ``psi + dpsi/db (b_trial - b)``; convergence (stationarity <= ``tol_kkt`` on the free
chords, tendon feasibility <= ``tol_feas``) is tested at every iterate, first with the previous
iterate's Hessian (the test depends on the gradient; any multipliers passing it certify
first-order optimality), and only when that fails is the Hessian evaluated there, unless the
last step was a small full Newton step (< ``H_REUSE_STEP``), after which the previous Hessian
serves for one more (chord-Newton) step. A solve is reported converged only after a passed
test; there is no exit on a small step.

Implementation note: the hot functions take the (N, 3) arrays and a module row index rather
than row views (``b[j]``): every array view or array argument costs numba an atomic
reference-count update, which was a large share of the run time.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

FD_H = 1e-4          # mm, step of the reference 10-point stencil (joint_derivs, checks only)
FK_TOL = 1e-11       # mm^2, FK residual tolerance (|Q_i - Q_j|^2 - l^2)
FK_MAX_ITER = 30
H_REUSE_STEP = 0.2   # mm, after a full Newton step smaller than this the next step keeps its Hessian
FK_MAX_JUMP = 0.6    # rad, an FK solve that moves psi further is treated as a branch jump

# row offsets of module_hessian_ad's work array (rows 0-15 as module_eval's W)
XV = 16       # unit radial direction of Q_k on its circle
XQD = 19      # [3 j + k]: tangent of Q_k along direction j
XDQD = 28     # tangent of dQ_k / dpsi_k
XCD = 37      # tangent of C_k = dQ_k / dbeta_k
XGD = 46      # tangent of Gam_k, then of the force f_k
XWD = 55      # [j]: twist of the frame along direction j
XOD = 58      # tangent of the centroid o, then of phi_k (per direction)
XTD = 61      # tangent of the torque tau, then of tau'
XDM = 64      # d psi_k / d beta_j
XSC = 67      # per point: drho, d2rho, rho
XTAU = 70     # tau, then phi_k = f_k . dQ_k
XTP = 71      # tau'
XROWS = 72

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
@njit(cache=True, inline='always')
def _points(b, psi, jm, tabs, c, a, l, W):
    """Top joint points ``Q_k`` (W rows 0-2) and ``dQ_k / dpsi_k`` (rows 3-5) of module row ``jm``."""
    for k in range(3):
        beta = b[jm, int(tabs[c, 33 + k])]
        s = (a * a - beta * beta + l * l) / (2.0 * l)
        rho2 = a * a - s * s
        if rho2 <= 0.0:
            return False
        rho = math.sqrt(rho2)
        cp = math.cos(psi[jm, k])
        sp = math.sin(psi[jm, k])
        for i in range(3):
            C = tabs[c, 3 * k + i] + s * tabs[c, 9 + 3 * k + i]
            w = tabs[c, 18 + 3 * k + i]
            z = 1.0 if i == 2 else 0.0
            W[k, i] = C + rho * (cp * w + sp * z)
            W[3 + k, i] = rho * (-sp * w + cp * z)
    return True


@njit(cache=True, inline='always')
def _fk_solve(b, psi, jm, r0, r1, r2, tabs, c, a, l, W):
    """Newton solve of the FK of module row ``jm`` in place from ``psi[jm]`` (``W`` rows 0-5:
    Q and dQ at the solution).

    The solution must lie within ``FK_MAX_JUMP`` of the reference angles ``(r0, r1, r2)`` (the
    last accepted FK solution; ``psi`` may be a tangent prediction from it). Returns False (psi
    restored to its entry value) when the FK does not converge, the circles do not exist, or
    the solution jumped (another assembly mode)."""
    p0 = psi[jm, 0]
    p1 = psi[jm, 1]
    p2 = psi[jm, 2]
    ll = l * l
    for it in range(FK_MAX_ITER):
        if not _points(b, psi, jm, tabs, c, a, l, W):
            break
        d01x = W[0, 0] - W[1, 0]
        d01y = W[0, 1] - W[1, 1]
        d01z = W[0, 2] - W[1, 2]
        d12x = W[1, 0] - W[2, 0]
        d12y = W[1, 1] - W[2, 1]
        d12z = W[1, 2] - W[2, 2]
        d20x = W[2, 0] - W[0, 0]
        d20y = W[2, 1] - W[0, 1]
        d20z = W[2, 2] - W[0, 2]
        F0 = d01x * d01x + d01y * d01y + d01z * d01z - ll
        F1 = d12x * d12x + d12y * d12y + d12z * d12z - ll
        F2 = d20x * d20x + d20y * d20y + d20z * d20z - ll
        if max(abs(F0), abs(F1), abs(F2)) < FK_TOL:
            if (abs(psi[jm, 0] - r0) > FK_MAX_JUMP or abs(psi[jm, 1] - r1) > FK_MAX_JUMP
                    or abs(psi[jm, 2] - r2) > FK_MAX_JUMP):
                break
            return True
        # J = [[a0, -b1, 0], [0, a1, -b2], [-b0, 0, a2]]
        a0 = 2.0 * (d01x * W[3 + 0, 0] + d01y * W[3 + 0, 1] + d01z * W[3 + 0, 2])
        b1 = 2.0 * (d01x * W[3 + 1, 0] + d01y * W[3 + 1, 1] + d01z * W[3 + 1, 2])
        a1 = 2.0 * (d12x * W[3 + 1, 0] + d12y * W[3 + 1, 1] + d12z * W[3 + 1, 2])
        b2 = 2.0 * (d12x * W[3 + 2, 0] + d12y * W[3 + 2, 1] + d12z * W[3 + 2, 2])
        a2 = 2.0 * (d20x * W[3 + 2, 0] + d20y * W[3 + 2, 1] + d20z * W[3 + 2, 2])
        b0 = 2.0 * (d20x * W[3 + 0, 0] + d20y * W[3 + 0, 1] + d20z * W[3 + 0, 2])
        det = a0 * a1 * a2 - b1 * b2 * b0
        if abs(det) < 1e-300:
            break
        # inverse of J applied to F (closed form for this sparsity)
        x0 = (a1 * a2 * F0 + b1 * a2 * F1 + b1 * b2 * F2) / det
        x1 = (b2 * b0 * F0 + a0 * a2 * F1 + a0 * b2 * F2) / det
        x2 = (a1 * b0 * F0 + b1 * b0 * F1 + a0 * a1 * F2) / det
        psi[jm, 0] -= x0
        psi[jm, 1] -= x1
        psi[jm, 2] -= x2
    psi[jm, 0] = p0
    psi[jm, 1] = p1
    psi[jm, 2] = p2
    return False


@njit(cache=True)
def module_fk_work(bm, psi, tab, a, l, Q, dQ):
    """Solve one module's FK in place (``psi`` (3,) updated, ``Q``, ``dQ`` filled); 1-D wrapper
    of :func:`_fk_solve` (allocating; not used on the solver's hot path).

    Returns False (psi restored) when the FK does not converge, the circles do not exist,
    or the solution jumped more than ``FK_MAX_JUMP`` (another assembly mode)."""
    W = np.empty((16, 3))
    bb = np.empty((1, 3))
    pp = np.empty((1, 3))
    tt = np.empty((1, tab.shape[0]))
    for i in range(3):
        bb[0, i] = bm[i]
        pp[0, i] = psi[i]
    tt[0, :] = tab
    ok = _fk_solve(bb, pp, 0, psi[0], psi[1], psi[2], tt, 0, a, l, W)
    for i in range(3):
        psi[i] = pp[0, i]
        for k in range(3):
            Q[k, i] = W[k, i]
            dQ[k, i] = W[3 + k, i]
    return ok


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
    W = np.zeros((16, 3))
    for k in range(3):
        for i in range(3):
            W[k, i] = Q[k, i]
    _frame_w(W)
    return W[6:9].copy(), W[15].copy()


@njit(cache=True, inline='always')
def _frame_w(W):
    """Top joint frame of the points in W rows 0-2: R into rows 6-8 (columns x, y, z), o into row 15."""
    for i in range(3):
        W[15, i] = (W[0, i] + W[1, i] + W[2, i]) / 3.0
    x0 = W[0, 0] - W[15, 0]
    x1 = W[0, 1] - W[15, 1]
    x2 = W[0, 2] - W[15, 2]
    n = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0 /= n
    x1 /= n
    x2 /= n
    u0 = W[1, 0] - W[0, 0]
    u1 = W[1, 1] - W[0, 1]
    u2 = W[1, 2] - W[0, 2]
    v0 = W[2, 0] - W[0, 0]
    v1 = W[2, 1] - W[0, 1]
    v2 = W[2, 2] - W[0, 2]
    z0 = u1 * v2 - u2 * v1
    z1 = u2 * v0 - u0 * v2
    z2 = u0 * v1 - u1 * v0
    n = math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
    z0 /= n
    z1 /= n
    z2 /= n
    W[6 + 0, 0] = x0
    W[6 + 1, 0] = x1
    W[6 + 2, 0] = x2
    W[6 + 0, 1] = z1 * x2 - z2 * x1
    W[6 + 1, 1] = z2 * x0 - z0 * x2
    W[6 + 2, 1] = z0 * x1 - z1 * x0
    W[6 + 0, 2] = z0
    W[6 + 1, 2] = z1
    W[6 + 2, 2] = z2


@njit(cache=True)
def joint_energy_at(bm, psi, tab, a, l, kappa):
    """(ok, energy) of the spherical joints at chords ``bm`` (3,), FK warm-started from ``psi``
    (3,, updated); 1-D allocating wrapper of :func:`module_eval` (checks, not the solver)."""
    W = np.empty((16, 3))
    bb = np.empty((1, 3))
    pp = np.empty((1, 3))
    pr = np.empty((1, 3))
    tt = np.empty((1, tab.shape[0]))
    G = np.zeros((1, 3))
    Dp = np.zeros((1, 3, 3))
    for i in range(3):
        bb[0, i] = bm[i]
        pp[0, i] = psi[i]
        pr[0, i] = psi[i]
    tt[0, :] = tab
    TH = np.zeros((1, 12))
    ok, e = module_eval(bb, pp, pr, 0, tt, 0, a, l, kappa, False, G, Dp, TH, W)
    for i in range(3):
        psi[i] = pp[0, i]
    return ok, e


@njit(cache=True)
def joint_derivs(bm, psi, tab, a, l, kappa, G, H):
    """Value, gradient (into G) and Hessian (into H) of the joint term by a 10-point stencil
    (step ``FD_H``). Reference for checking the analytic derivatives; the solver does not use it.

    ``psi`` must already solve the FK at ``bm``. Returns (ok, value).
    """
    h = FD_H
    ps = np.empty(3)
    x = np.empty(3)
    fp = np.empty(3)
    fm = np.empty(3)
    for i in range(3):
        x[i] = bm[i]
        ps[i] = psi[i]
    ok, f0 = joint_energy_at(x, ps, tab, a, l, kappa)
    if not ok:
        return False, 0.0
    for i in range(3):
        for q in range(3):
            ps[q] = psi[q]
        x[i] = bm[i] + h
        ok, fp[i] = joint_energy_at(x, ps, tab, a, l, kappa)
        if not ok:
            return False, 0.0
        for q in range(3):
            ps[q] = psi[q]
        x[i] = bm[i] - h
        ok, fm[i] = joint_energy_at(x, ps, tab, a, l, kappa)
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
            ok, fpp = joint_energy_at(x, ps, tab, a, l, kappa)
            if not ok:
                return False, 0.0
            for q in range(3):
                ps[q] = psi[q]
            x[i] = bm[i] - h
            x[j] = bm[j] - h
            ok, fmm = joint_energy_at(x, ps, tab, a, l, kappa)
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
    if th < 1e-4:
        t2 = th * th
        return 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0
    return th / sn


@njit(cache=True, inline='always')
def module_eval(b, psi, psr, jm, tabs, c, a, l, kappa, grad, G, Dp, TH, W):
    """FK, joint energy and (``grad``) its analytic gradient of module row ``jm``.

    ``b``, ``psi``, ``psr`` are (N, 3) arrays (chords, FK angles, reference angles), ``tabs[c]``
    the module's chirality table; rows are addressed by index, not sliced, so the hot path makes
    no array views (each view costs an atomic reference-count update). The FK is solved in place
    from ``psi[jm]`` (a warm start or tangent prediction) and must stay within ``FK_MAX_JUMP`` of
    ``psr[jm]``. With ``grad``, ``G[jm]`` receives d g_c / d b and ``Dp[jm]`` (3, 3) the FK
    sensitivity ``d psi_k / d b_j`` (for tangent predictions) and ``TH[jm]`` (12,) the joint
    angles (for :func:`module_hessian_ad` at the same point). ``W`` is a (16, 3) work array.
    Returns (ok, energy).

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
    # W rows: 0-2 Q, 3-5 dQ/dpsi, 6-8 R, 9-11 C = dQ_k/dbeta_k (fixed psi), 12-14 Gam (link
    # terms of dE/dQ_k, then the forces f_k), 15 o
    if not _fk_solve(b, psi, jm, psr[jm, 0], psr[jm, 1], psr[jm, 2], tabs, c, a, l, W):
        return False, 0.0
    _frame_w(W)
    if grad:
        for k in range(3):
            for i in range(3):
                W[12 + k, i] = 0.0
    tx = 0.0
    ty = 0.0
    tz = 0.0
    acc = 0.0
    for m in range(6):
        lo = int(tabs[c, 36 + m])
        hi = int(tabs[c, 42 + m])
        n0 = W[hi, 0] - tabs[c, 3 * lo]
        n1 = W[hi, 1] - tabs[c, 3 * lo + 1]
        n2 = W[hi, 2] - tabs[c, 3 * lo + 2]
        nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        u0 = n0 / nn
        u1 = n1 / nn
        u2 = n2 / nn
        # lower end: angle to the rest direction in the bottom frame
        y0 = tabs[c, 48 + 3 * m]
        y1 = tabs[c, 49 + 3 * m]
        y2 = tabs[c, 50 + 3 * m]
        cx = u1 * y2 - u2 * y1
        cy = u2 * y0 - u0 * y2
        cz = u0 * y1 - u1 * y0
        sn1 = math.sqrt(cx * cx + cy * cy + cz * cz)
        cs1 = u0 * y0 + u1 * y1 + u2 * y2
        th1 = math.atan2(sn1, cs1)
        # upper end: angle to the rest direction carried by the top frame, c = R c_top
        q0 = tabs[c, 66 + 3 * m]
        q1 = tabs[c, 67 + 3 * m]
        q2 = tabs[c, 68 + 3 * m]
        c0 = W[6 + 0, 0] * q0 + W[6 + 0, 1] * q1 + W[6 + 0, 2] * q2
        c1 = W[6 + 1, 0] * q0 + W[6 + 1, 1] * q1 + W[6 + 1, 2] * q2
        c2 = W[6 + 2, 0] * q0 + W[6 + 2, 1] * q1 + W[6 + 2, 2] * q2
        ex = u1 * c2 - u2 * c1
        ey = u2 * c0 - u0 * c2
        ez = u0 * c1 - u1 * c0
        sn2 = math.sqrt(ex * ex + ey * ey + ez * ez)
        cs2 = u0 * c0 + u1 * c1 + u2 * c2
        th2 = math.atan2(sn2, cs2)
        acc += th1 * th1 + th2 * th2
        if grad:
            TH[jm, 2 * m] = th1
            TH[jm, 2 * m + 1] = th2
            f1 = _theta_over_sin(sn1, th1) / nn
            f2 = _theta_over_sin(sn2, th2)
            g2 = f2 / nn
            W[12 + hi, 0] -= f1 * (y0 - cs1 * u0) + g2 * (c0 - cs2 * u0)
            W[12 + hi, 1] -= f1 * (y1 - cs1 * u1) + g2 * (c1 - cs2 * u1)
            W[12 + hi, 2] -= f1 * (y2 - cs1 * u2) + g2 * (c2 - cs2 * u2)
            # c x d(theta2^2/2)/dc = -f2 c x u^  (= +f2 u^ x c)
            tx += f2 * ex
            ty += f2 * ey
            tz += f2 * ez
    energy = 0.5 * kappa * acc
    if not grad:
        return True, energy
    # twist of the top frame: w = M^-1 sum r_k x dQ_k, M^-1 = (2 / (3 r^2)) (I - z z^T / 2)
    zx = W[6 + 0, 2]
    zy = W[6 + 1, 2]
    zz = W[6 + 2, 2]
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
        rx = W[k, 0] - W[15, 0]
        ry = W[k, 1] - W[15, 1]
        rz = W[k, 2] - W[15, 2]
        W[12 + k, 0] += ty * rz - tz * ry
        W[12 + k, 1] += tz * rx - tx * rz
        W[12 + k, 2] += tx * ry - ty * rx
        beta = b[jm, int(tabs[c, 33 + k])]
        s = (a * a - beta * beta + ll) / (2.0 * l)
        rho = math.sqrt(a * a - s * s)
        ds = -beta / l
        drr = -s * ds / (rho * rho)          # (d rho / d beta) / rho
        pc = 0.0
        pq = 0.0
        for i in range(3):
            ci = ds * tabs[c, 9 + 3 * k + i] + drr * (W[k, i] - tabs[c, 3 * k + i] - s * tabs[c, 9 + 3 * k + i])
            W[9 + k, i] = ci
            pc += W[12 + k, i] * ci
            pq += W[12 + k, i] * W[3 + k, i]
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
    d01x = W[0, 0] - W[1, 0]
    d01y = W[0, 1] - W[1, 1]
    d01z = W[0, 2] - W[1, 2]
    d12x = W[1, 0] - W[2, 0]
    d12y = W[1, 1] - W[2, 1]
    d12z = W[1, 2] - W[2, 2]
    d20x = W[2, 0] - W[0, 0]
    d20y = W[2, 1] - W[0, 1]
    d20z = W[2, 2] - W[0, 2]
    a0 = d01x * W[3 + 0, 0] + d01y * W[3 + 0, 1] + d01z * W[3 + 0, 2]
    b1 = d01x * W[3 + 1, 0] + d01y * W[3 + 1, 1] + d01z * W[3 + 1, 2]
    a1 = d12x * W[3 + 1, 0] + d12y * W[3 + 1, 1] + d12z * W[3 + 1, 2]
    b2 = d12x * W[3 + 2, 0] + d12y * W[3 + 2, 1] + d12z * W[3 + 2, 2]
    a2 = d20x * W[3 + 2, 0] + d20y * W[3 + 2, 1] + d20z * W[3 + 2, 2]
    b0 = d20x * W[3 + 0, 0] + d20y * W[3 + 0, 1] + d20z * W[3 + 0, 2]
    A0 = d01x * W[9 + 0, 0] + d01y * W[9 + 0, 1] + d01z * W[9 + 0, 2]
    B1 = d01x * W[9 + 1, 0] + d01y * W[9 + 1, 1] + d01z * W[9 + 1, 2]
    A1 = d12x * W[9 + 1, 0] + d12y * W[9 + 1, 1] + d12z * W[9 + 1, 2]
    B2 = d12x * W[9 + 2, 0] + d12y * W[9 + 2, 1] + d12z * W[9 + 2, 2]
    A2 = d20x * W[9 + 2, 0] + d20y * W[9 + 2, 1] + d20z * W[9 + 2, 2]
    B0 = d20x * W[9 + 0, 0] + d20y * W[9 + 0, 1] + d20z * W[9 + 0, 2]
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
    ch0 = int(tabs[c, 33])
    ch1 = int(tabs[c, 34])
    ch2 = int(tabs[c, 35])
    G[jm, ch0] = kappa * (ps0 + phi0 * e00 + phi1 * e10 + phi2 * e20)
    G[jm, ch1] = kappa * (ps1 + phi0 * e01 + phi1 * e11 + phi2 * e21)
    G[jm, ch2] = kappa * (ps2 + phi0 * e02 + phi1 * e12 + phi2 * e22)
    Dp[jm, 0, ch0] = e00
    Dp[jm, 0, ch1] = e01
    Dp[jm, 0, ch2] = e02
    Dp[jm, 1, ch0] = e10
    Dp[jm, 1, ch1] = e11
    Dp[jm, 1, ch2] = e12
    Dp[jm, 2, ch0] = e20
    Dp[jm, 2, ch1] = e21
    Dp[jm, 2, ch2] = e22
    return True, energy


@njit(cache=True, inline='always')
def _h_theta(sn, cs, th):
    """``(d/dtheta (theta / sin theta)) / theta`` (series near 0)."""
    if th < 1e-2:
        t2 = th * th
        return 1.0 / 3.0 + 7.0 * t2 / 90.0 + 31.0 * t2 * t2 / 2520.0
    return (sn - th * cs) / (th * sn * sn)


@njit(cache=True, inline='always')
def module_hessian_ad(b, psi, jm, tabs, c, a, l, kappa, TH, H, X):
    """Exact Hessian of the joint term (into ``H``) by forward-mode differentiation of
    :func:`module_eval`'s gradient along the FK solution manifold.

    ``psi[jm]`` must solve the FK at ``b[jm]``, and ``TH[jm]`` hold the joint angles that
    :func:`module_eval` computed there (the same numbers: the points are recomputed from the
    same ``b``, ``psi``). The three tangent directions are ``beta_dot = e_j``,
    ``psi_dot = d psi / d beta e_j``; along them the top plate moves rigidly, so the frame turns
    with the twist of the top points' tangents, and every quantity of the gradient formula
    (link directions, rest directions ``c = R c_top``, ``theta / sin theta``, the torque
    term, ``dQ/dpsi``, ``dQ/dbeta`` and the FK sensitivity ``-F_psi^-1 F_beta``) gets its
    directional derivative in closed form; no transcendental function is evaluated beyond
    the gradient's own. ``X`` is a (XROWS, 3) work array. Returns ok.
    """
    # X rows: 0-15 as module_eval's W (Q, dQ, R, C, Gam, o); XV.. offsets below
    W = X
    if not _points(b, psi, jm, tabs, c, a, l, W):
        return False
    _frame_w(W)
    ll = l * l
    d2s = -1.0 / l
    for k in range(3):
        beta = b[jm, int(tabs[c, 33 + k])]
        s = (a * a - beta * beta + ll) / (2.0 * l)
        rho = math.sqrt(a * a - s * s)
        ds = -beta / l
        drho = -s * ds / rho
        d2rho = -(ds * ds + s * d2s + drho * drho) / rho
        X[XSC + k, 0] = drho
        X[XSC + k, 1] = d2rho
        X[XSC + k, 2] = rho
        for i in range(3):
            ek = tabs[c, 9 + 3 * k + i]
            v = (W[k, i] - tabs[c, 3 * k + i] - s * ek) / rho
            X[XV + k, i] = v
            W[9 + k, i] = ds * ek + drho * v
    # FK matrices (halved) and the sensitivity D = -F_psi^-1 F_beta
    d01x = W[0, 0] - W[1, 0]
    d01y = W[0, 1] - W[1, 1]
    d01z = W[0, 2] - W[1, 2]
    d12x = W[1, 0] - W[2, 0]
    d12y = W[1, 1] - W[2, 1]
    d12z = W[1, 2] - W[2, 2]
    d20x = W[2, 0] - W[0, 0]
    d20y = W[2, 1] - W[0, 1]
    d20z = W[2, 2] - W[0, 2]
    a0 = d01x * W[3 + 0, 0] + d01y * W[3 + 0, 1] + d01z * W[3 + 0, 2]
    b1 = d01x * W[3 + 1, 0] + d01y * W[3 + 1, 1] + d01z * W[3 + 1, 2]
    a1 = d12x * W[3 + 1, 0] + d12y * W[3 + 1, 1] + d12z * W[3 + 1, 2]
    b2 = d12x * W[3 + 2, 0] + d12y * W[3 + 2, 1] + d12z * W[3 + 2, 2]
    a2 = d20x * W[3 + 2, 0] + d20y * W[3 + 2, 1] + d20z * W[3 + 2, 2]
    b0 = d20x * W[3 + 0, 0] + d20y * W[3 + 0, 1] + d20z * W[3 + 0, 2]
    A0 = d01x * W[9 + 0, 0] + d01y * W[9 + 0, 1] + d01z * W[9 + 0, 2]
    B1 = d01x * W[9 + 1, 0] + d01y * W[9 + 1, 1] + d01z * W[9 + 1, 2]
    A1 = d12x * W[9 + 1, 0] + d12y * W[9 + 1, 1] + d12z * W[9 + 1, 2]
    B2 = d12x * W[9 + 2, 0] + d12y * W[9 + 2, 1] + d12z * W[9 + 2, 2]
    A2 = d20x * W[9 + 2, 0] + d20y * W[9 + 2, 1] + d20z * W[9 + 2, 2]
    B0 = d20x * W[9 + 0, 0] + d20y * W[9 + 0, 1] + d20z * W[9 + 0, 2]
    det = a0 * a1 * a2 - b1 * b2 * b0
    if abs(det) < 1e-300:
        return False
    inv = 1.0 / det
    j00 = a1 * a2 * inv
    j01 = b1 * a2 * inv
    j02 = b1 * b2 * inv
    j10 = b2 * b0 * inv
    j11 = a0 * a2 * inv
    j12 = a0 * b2 * inv
    j20 = a1 * b0 * inv
    j21 = b1 * b0 * inv
    j22 = a0 * a1 * inv
    X[XDM + 0, 0] = -(j00 * A0 - j02 * B0)
    X[XDM + 0, 1] = -(-j00 * B1 + j01 * A1)
    X[XDM + 0, 2] = -(-j01 * B2 + j02 * A2)
    X[XDM + 1, 0] = -(j10 * A0 - j12 * B0)
    X[XDM + 1, 1] = -(-j10 * B1 + j11 * A1)
    X[XDM + 1, 2] = -(-j11 * B2 + j12 * A2)
    X[XDM + 2, 0] = -(j20 * A0 - j22 * B0)
    X[XDM + 2, 1] = -(-j20 * B1 + j21 * A1)
    X[XDM + 2, 2] = -(-j21 * B2 + j22 * A2)
    # tangents of Q, dQ/dpsi, dQ/dbeta; centroid and twist per direction
    sc = 2.0 / ll
    zx = W[6 + 0, 2]
    zy = W[6 + 1, 2]
    zz = W[6 + 2, 2]
    for j in range(3):
        for i in range(3):
            X[XOD + j, i] = 0.0
        for k in range(3):
            bd = 1.0 if k == j else 0.0
            pd = X[XDM + k, j]
            drho = X[XSC + k, 0]
            d2rho = X[XSC + k, 1]
            rho = X[XSC + k, 2]
            for i in range(3):
                vp = W[3 + k, i] / rho
                X[XQD + 3 * j + k, i] = W[9 + k, i] * bd + W[3 + k, i] * pd
                X[XDQD + 3 * j + k, i] = drho * vp * bd - rho * X[XV + k, i] * pd
                X[XCD + 3 * j + k, i] = (d2s * tabs[c, 9 + 3 * k + i] + d2rho * X[XV + k, i]) * bd + drho * vp * pd
                X[XOD + j, i] += X[XQD + 3 * j + k, i] / 3.0
        mx = 0.0
        my = 0.0
        mz = 0.0
        for k in range(3):
            rx = W[k, 0] - W[15, 0]
            ry = W[k, 1] - W[15, 1]
            rz = W[k, 2] - W[15, 2]
            qx = X[XQD + 3 * j + k, 0]
            qy = X[XQD + 3 * j + k, 1]
            qz = X[XQD + 3 * j + k, 2]
            mx += ry * qz - rz * qy
            my += rz * qx - rx * qz
            mz += rx * qy - ry * qx
        mdz = 0.5 * (mx * zx + my * zy + mz * zz)
        X[XWD + j, 0] = sc * (mx - mdz * zx)
        X[XWD + j, 1] = sc * (my - mdz * zy)
        X[XWD + j, 2] = sc * (mz - mdz * zz)
    for k in range(9):
        for i in range(3):
            X[XGD + k, i] = 0.0
    for k in range(3):
        for i in range(3):
            W[12 + k, i] = 0.0
            X[XTAU, i] = 0.0
            X[XTD + k, i] = 0.0
    # link terms and their tangents
    for m in range(6):
        lo = int(tabs[c, 36 + m])
        hi = int(tabs[c, 42 + m])
        n0 = W[hi, 0] - tabs[c, 3 * lo]
        n1 = W[hi, 1] - tabs[c, 3 * lo + 1]
        n2 = W[hi, 2] - tabs[c, 3 * lo + 2]
        nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        u0 = n0 / nn
        u1 = n1 / nn
        u2 = n2 / nn
        y0 = tabs[c, 48 + 3 * m]
        y1 = tabs[c, 49 + 3 * m]
        y2 = tabs[c, 50 + 3 * m]
        cx = u1 * y2 - u2 * y1
        cy = u2 * y0 - u0 * y2
        cz = u0 * y1 - u1 * y0
        sn1 = math.sqrt(cx * cx + cy * cy + cz * cz)
        cs1 = u0 * y0 + u1 * y1 + u2 * y2
        th1 = TH[jm, 2 * m]
        f1 = _theta_over_sin(sn1, th1)
        h1 = _h_theta(sn1, cs1, th1)
        q0 = tabs[c, 66 + 3 * m]
        q1 = tabs[c, 67 + 3 * m]
        q2 = tabs[c, 68 + 3 * m]
        c0 = W[6 + 0, 0] * q0 + W[6 + 0, 1] * q1 + W[6 + 0, 2] * q2
        c1 = W[6 + 1, 0] * q0 + W[6 + 1, 1] * q1 + W[6 + 1, 2] * q2
        c2 = W[6 + 2, 0] * q0 + W[6 + 2, 1] * q1 + W[6 + 2, 2] * q2
        ex = u1 * c2 - u2 * c1
        ey = u2 * c0 - u0 * c2
        ez = u0 * c1 - u1 * c0
        sn2 = math.sqrt(ex * ex + ey * ey + ez * ez)
        cs2 = u0 * c0 + u1 * c1 + u2 * c2
        th2 = TH[jm, 2 * m + 1]
        f2 = _theta_over_sin(sn2, th2)
        h2 = _h_theta(sn2, cs2, th2)
        # A1 = (y - cs1 u) / nn, A2 = (c - cs2 u) / nn; Gam_hi -= f1 A1 + f2 A2; tau += f2 u x c
        p0 = (y0 - cs1 * u0) / nn
        p1 = (y1 - cs1 * u1) / nn
        p2 = (y2 - cs1 * u2) / nn
        r0 = (c0 - cs2 * u0) / nn
        r1 = (c1 - cs2 * u1) / nn
        r2 = (c2 - cs2 * u2) / nn
        W[12 + hi, 0] -= f1 * p0 + f2 * r0
        W[12 + hi, 1] -= f1 * p1 + f2 * r1
        W[12 + hi, 2] -= f1 * p2 + f2 * r2
        X[XTAU, 0] += f2 * ex
        X[XTAU, 1] += f2 * ey
        X[XTAU, 2] += f2 * ez
        for j in range(3):
            nd0 = X[XQD + 3 * j + hi, 0]
            nd1 = X[XQD + 3 * j + hi, 1]
            nd2 = X[XQD + 3 * j + hi, 2]
            ndn = (u0 * nd0 + u1 * nd1 + u2 * nd2) / nn
            ud0 = nd0 / nn - u0 * ndn
            ud1 = nd1 / nn - u1 * ndn
            ud2 = nd2 / nn - u2 * ndn
            cs1d = ud0 * y0 + ud1 * y1 + ud2 * y2
            f1d = -h1 * f1 * cs1d
            w0 = X[XWD + j, 0]
            w1 = X[XWD + j, 1]
            w2 = X[XWD + j, 2]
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
            X[XGD + 3 * j + hi, 0] -= f1d * p0 + f1 * pd0 + f2d * r0 + f2 * rd0
            X[XGD + 3 * j + hi, 1] -= f1d * p1 + f1 * pd1 + f2d * r1 + f2 * rd1
            X[XGD + 3 * j + hi, 2] -= f1d * p2 + f1 * pd2 + f2d * r2 + f2 * rd2
            # d/dt f2 u x c = f2d u x c + f2 (ud x c + u x cd)
            X[XTD + j, 0] += f2d * ex + f2 * (ud1 * c2 - ud2 * c1 + u1 * cd2 - u2 * cd1)
            X[XTD + j, 1] += f2d * ey + f2 * (ud2 * c0 - ud0 * c2 + u2 * cd0 - u0 * cd2)
            X[XTD + j, 2] += f2d * ez + f2 * (ud0 * c1 - ud1 * c0 + u0 * cd1 - u1 * cd0)
    # tau' = sc (tau - (z.tau) z / 2) and its tangents
    ztau = zx * X[XTAU, 0] + zy * X[XTAU, 1] + zz * X[XTAU, 2]
    X[XTP, 0] = sc * (X[XTAU, 0] - 0.5 * ztau * zx)
    X[XTP, 1] = sc * (X[XTAU, 1] - 0.5 * ztau * zy)
    X[XTP, 2] = sc * (X[XTAU, 2] - 0.5 * ztau * zz)
    for j in range(3):
        zdx = X[XWD + j, 1] * zz - X[XWD + j, 2] * zy
        zdy = X[XWD + j, 2] * zx - X[XWD + j, 0] * zz
        zdz = X[XWD + j, 0] * zy - X[XWD + j, 1] * zx
        ztd = (zdx * X[XTAU, 0] + zdy * X[XTAU, 1] + zdz * X[XTAU, 2]
               + zx * X[XTD + j, 0] + zy * X[XTD + j, 1] + zz * X[XTD + j, 2])
        t0 = sc * (X[XTD + j, 0] - 0.5 * ztd * zx - 0.5 * ztau * zdx)
        t1 = sc * (X[XTD + j, 1] - 0.5 * ztd * zy - 0.5 * ztau * zdy)
        t2 = sc * (X[XTD + j, 2] - 0.5 * ztd * zz - 0.5 * ztau * zdz)
        X[XTD + j, 0] = t0
        X[XTD + j, 1] = t1
        X[XTD + j, 2] = t2
    # forces f_k = Gam_k + tau' x r_k and tangents; phi_k = f_k . dQ_k (into tau's row, no
    # longer needed), ps_k = f_k . C_k
    for k in range(3):
        rx = W[k, 0] - W[15, 0]
        ry = W[k, 1] - W[15, 1]
        rz = W[k, 2] - W[15, 2]
        for j in range(3):
            rdx = X[XQD + 3 * j + k, 0] - X[XOD + j, 0]
            rdy = X[XQD + 3 * j + k, 1] - X[XOD + j, 1]
            rdz = X[XQD + 3 * j + k, 2] - X[XOD + j, 2]
            X[XGD + 3 * j + k, 0] += X[XTD + j, 1] * rz - X[XTD + j, 2] * ry + X[XTP, 1] * rdz - X[XTP, 2] * rdy
            X[XGD + 3 * j + k, 1] += X[XTD + j, 2] * rx - X[XTD + j, 0] * rz + X[XTP, 2] * rdx - X[XTP, 0] * rdz
            X[XGD + 3 * j + k, 2] += X[XTD + j, 0] * ry - X[XTD + j, 1] * rx + X[XTP, 0] * rdy - X[XTP, 1] * rdx
        W[12 + k, 0] += X[XTP, 1] * rz - X[XTP, 2] * ry
        W[12 + k, 1] += X[XTP, 2] * rx - X[XTP, 0] * rz
        W[12 + k, 2] += X[XTP, 0] * ry - X[XTP, 1] * rx
        X[XTAU, k] = W[12 + k, 0] * W[3 + k, 0] + W[12 + k, 1] * W[3 + k, 1] + W[12 + k, 2] * W[3 + k, 2]
    for j in range(3):
        # J-dot and F_beta-dot (halved), d01-dot etc.
        e01x = X[XQD + 3 * j, 0] - X[XQD + 3 * j + 1, 0]
        e01y = X[XQD + 3 * j, 1] - X[XQD + 3 * j + 1, 1]
        e01z = X[XQD + 3 * j, 2] - X[XQD + 3 * j + 1, 2]
        e12x = X[XQD + 3 * j + 1, 0] - X[XQD + 3 * j + 2, 0]
        e12y = X[XQD + 3 * j + 1, 1] - X[XQD + 3 * j + 2, 1]
        e12z = X[XQD + 3 * j + 1, 2] - X[XQD + 3 * j + 2, 2]
        e20x = X[XQD + 3 * j + 2, 0] - X[XQD + 3 * j, 0]
        e20y = X[XQD + 3 * j + 2, 1] - X[XQD + 3 * j, 1]
        e20z = X[XQD + 3 * j + 2, 2] - X[XQD + 3 * j, 2]
        k0 = 3 * j
        k1 = 3 * j + 1
        k2 = 3 * j + 2
        a0d = (e01x * W[3 + 0, 0] + e01y * W[3 + 0, 1] + e01z * W[3 + 0, 2]
               + d01x * X[XDQD + k0, 0] + d01y * X[XDQD + k0, 1] + d01z * X[XDQD + k0, 2])
        b1d = (e01x * W[3 + 1, 0] + e01y * W[3 + 1, 1] + e01z * W[3 + 1, 2]
               + d01x * X[XDQD + k1, 0] + d01y * X[XDQD + k1, 1] + d01z * X[XDQD + k1, 2])
        a1d = (e12x * W[3 + 1, 0] + e12y * W[3 + 1, 1] + e12z * W[3 + 1, 2]
               + d12x * X[XDQD + k1, 0] + d12y * X[XDQD + k1, 1] + d12z * X[XDQD + k1, 2])
        b2d = (e12x * W[3 + 2, 0] + e12y * W[3 + 2, 1] + e12z * W[3 + 2, 2]
               + d12x * X[XDQD + k2, 0] + d12y * X[XDQD + k2, 1] + d12z * X[XDQD + k2, 2])
        a2d = (e20x * W[3 + 2, 0] + e20y * W[3 + 2, 1] + e20z * W[3 + 2, 2]
               + d20x * X[XDQD + k2, 0] + d20y * X[XDQD + k2, 1] + d20z * X[XDQD + k2, 2])
        b0d = (e20x * W[3 + 0, 0] + e20y * W[3 + 0, 1] + e20z * W[3 + 0, 2]
               + d20x * X[XDQD + k0, 0] + d20y * X[XDQD + k0, 1] + d20z * X[XDQD + k0, 2])
        A0d = (e01x * W[9 + 0, 0] + e01y * W[9 + 0, 1] + e01z * W[9 + 0, 2]
               + d01x * X[XCD + k0, 0] + d01y * X[XCD + k0, 1] + d01z * X[XCD + k0, 2])
        B1d = (e01x * W[9 + 1, 0] + e01y * W[9 + 1, 1] + e01z * W[9 + 1, 2]
               + d01x * X[XCD + k1, 0] + d01y * X[XCD + k1, 1] + d01z * X[XCD + k1, 2])
        A1d = (e12x * W[9 + 1, 0] + e12y * W[9 + 1, 1] + e12z * W[9 + 1, 2]
               + d12x * X[XCD + k1, 0] + d12y * X[XCD + k1, 1] + d12z * X[XCD + k1, 2])
        B2d = (e12x * W[9 + 2, 0] + e12y * W[9 + 2, 1] + e12z * W[9 + 2, 2]
               + d12x * X[XCD + k2, 0] + d12y * X[XCD + k2, 1] + d12z * X[XCD + k2, 2])
        A2d = (e20x * W[9 + 2, 0] + e20y * W[9 + 2, 1] + e20z * W[9 + 2, 2]
               + d20x * X[XCD + k2, 0] + d20y * X[XCD + k2, 1] + d20z * X[XCD + k2, 2])
        B0d = (e20x * W[9 + 0, 0] + e20y * W[9 + 0, 1] + e20z * W[9 + 0, 2]
               + d20x * X[XCD + k0, 0] + d20y * X[XCD + k0, 1] + d20z * X[XCD + k0, 2])
        # Ddot = -J^-1 (Jdot D + F_beta-dot); rows of Jdot: [a0d, -b1d, 0], [0, a1d, -b2d], [-b0d, 0, a2d]
        for k in range(3):
            kk = 3 * j + k
            X[XOD + j, k] = (X[XGD + kk, 0] * W[3 + k, 0] + X[XGD + kk, 1] * W[3 + k, 1]
                             + X[XGD + kk, 2] * W[3 + k, 2] + W[12 + k, 0] * X[XDQD + kk, 0]
                             + W[12 + k, 1] * X[XDQD + kk, 1] + W[12 + k, 2] * X[XDQD + kk, 2])
        for q in range(3):
            fb0 = A0d if q == 0 else (-B1d if q == 1 else 0.0)
            fb1 = 0.0 if q == 0 else (A1d if q == 1 else -B2d)
            fb2 = -B0d if q == 0 else (0.0 if q == 1 else A2d)
            m0 = a0d * X[XDM + 0, q] - b1d * X[XDM + 1, q] + fb0
            m1 = a1d * X[XDM + 1, q] - b2d * X[XDM + 2, q] + fb1
            m2 = -b0d * X[XDM + 0, q] + a2d * X[XDM + 2, q] + fb2
            dd0 = -(j00 * m0 + j01 * m1 + j02 * m2)
            dd1 = -(j10 * m0 + j11 * m1 + j12 * m2)
            dd2 = -(j20 * m0 + j21 * m1 + j22 * m2)
            # column q of Gdot_beta along direction j: ps_q-dot + sum_k phi_k-dot D_kq + phi_k Ddot_kq
            acc = (X[XTAU, 0] * dd0 + X[XTAU, 1] * dd1 + X[XTAU, 2] * dd2
                   + X[XOD + j, 0] * X[XDM + 0, q] + X[XOD + j, 1] * X[XDM + 1, q] + X[XOD + j, 2] * X[XDM + 2, q])
            kq = 3 * j + q
            acc += (X[XGD + kq, 0] * W[9 + q, 0] + X[XGD + kq, 1] * W[9 + q, 1]
                    + X[XGD + kq, 2] * W[9 + q, 2] + W[12 + q, 0] * X[XCD + kq, 0]
                    + W[12 + q, 1] * X[XCD + kq, 1] + W[12 + q, 2] * X[XCD + kq, 2])
            H[int(tabs[c, 33 + q]), int(tabs[c, 33 + j])] = kappa * acc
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
    """(ok, total energy) of the arm at chords ``b`` (N,3); ``psi`` (N,3) updated by the FK
    (warm-started from, and within ``FK_MAX_JUMP`` of, its entry value)."""
    a = prm[P_A]
    l = prm[P_L]
    kappa = prm[P_KAPPA]
    b_ini = prm[P_BINI]
    N = b.shape[0]
    W = np.empty((16, 3))
    psr = psi.copy()
    G = np.zeros((N, 3))
    Dp = np.zeros((N, 3, 3))
    TH = np.zeros((N, 12))
    tot = 0.0
    for j in range(N):
        ok, e = module_eval(b, psi, psr, j, tabs, chir[j], a, l, kappa, False, G, Dp, TH, W)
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


@njit(cache=True, inline='always')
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


@njit(cache=True, inline='always')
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
def _active_set(b, G, H, r, T, mode, Tn, free, pin, Hinv_rhs, prm, stats, ws, iw):
    """Tendon modes, chord activity and multipliers for the Newton model (G, H) at ``b``.

    A few passes until the modes are consistent; ``T`` receives the (clamped) multipliers,
    ``mode`` and ``free`` are updated, ``Hinv_rhs[j]`` = H_F^-1 [G_F, e_1, e_2, e_3] of the final
    pass. Chords marked in ``pin`` are held at their bound whatever their multiplier sign
    (used for the step only, never for the KKT test). Returns (ok, consistent): ok False when
    the Schur complement is singular.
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
                free[j, k] = not ((at_up and gt < 0.0) or (at_lo and gt > 0.0) or pin[j, k])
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
        # a stalled tendon without shortfall (r = 0) whose face has no free chord is not
        # stalled: its tension is not unique, report the smallest consistent value (as TAUT)
        for k in range(3):
            if mode[k] == STALL and nfree[k] == 0 and r[k] <= tolf:
                mode[k] = TAUT
                changed = True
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
                fr = not ((at_up and gt < 0.0) or (at_lo and gt > 0.0) or pin[j, k])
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


@njit(cache=True, inline='always')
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
    fails is the exact Hessian evaluated at the iterate, the active set recomputed from the
    modes the iterate started with, the test repeated and a Newton step taken. After a small
    full Newton step (< ``H_REUSE_STEP``) the previous Hessian and its active set serve for the
    next step instead. Converged is returned only from a passed test.

    Chord bounds: a free chord at a bound whose Newton step points out of the box is held at
    the bound for that step (the clipped step would in general not descend), and when the
    first, projected trial step is rejected the next trial stops at the first bound reached.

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
    bnd_eps = 1e-12 * b_ini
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
    TH = np.zeros((N, 12))         # joint angles at b (for the Hessian)
    THt = np.zeros((N, 12))
    Hj = np.zeros((3, 3))
    free = np.zeros((N, 3), dtype=np.bool_)
    nopin = np.zeros((N, 3), dtype=np.bool_)
    pin = np.zeros((N, 3), dtype=np.bool_)
    Hinv_rhs = np.zeros((N, 3, 4))
    step = np.zeros((N, 3))
    bt = np.zeros((N, 3))
    psit = np.zeros((N, 3))
    Tn = np.zeros(3)
    T0 = np.zeros(3)
    mode0 = np.zeros(3, dtype=np.int64)
    r = np.zeros(3)
    W = np.zeros((16, 3))
    XH = np.zeros((XROWS, 3))
    ws = np.zeros((21, 4))
    iw = np.zeros(6, dtype=np.int64)
    # make the state consistent: FK, energy and gradient at the start
    for j in range(N):
        for k in range(3):
            psit[j, k] = psi[j, k]
    for j in range(N):
        ok, Ej[j] = module_eval(b, psi, psit, j, tabs, chir[j], a, l, kappa, True, Gj, Dp, TH, W)
        if not ok:
            return False, 0, 0.0
    have_H = False
    reuse_ok = False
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
        reuse = False
        if have_H:
            for k in range(3):
                T0[k] = T[k]
                mode0[k] = mode[k]
            ok, consistent = _active_set(b, G, H, r, T, mode, Tn, free, nopin, Hinv_rhs, prm, stats, ws, iw)
            if ok and consistent:
                stat, feas = _kkt(G, r, T, mode, free)
                if stat <= tolk and feas <= tolf:
                    return True, it, energy
            if ok and reuse_ok:
                reuse = True
            else:
                for k in range(3):
                    T[k] = T0[k]
                    mode[k] = mode0[k]
        if not reuse:
            # ---- Hessian at this iterate ---------------------------------------------
            for j in range(N):
                if not module_hessian_ad(b, psi, j, tabs, chir[j], a, l, kappa, TH, Hj, XH):
                    return False, it, energy
                for k in range(3):
                    g2, d1, d2 = gamma_sq_derivs(b[j, k], b_ini)
                    for q in range(3):
                        H[j, k, q] = Hj[k, q]
                    H[j, k, k] += 0.5 * s[j, k] * d2
            have_H = True
            # ---- active set / tendon modes, KKT check ----------------------------------
            ok, converged_pass = _active_set(b, G, H, r, T, mode, Tn, free, nopin, Hinv_rhs, prm, stats, ws, iw)
            if not ok:
                return False, it, energy
            stat, feas = _kkt(G, r, T, mode, free)
            if converged_pass and stat <= tolk and feas <= tolf:
                return True, it, energy
        # ---- Newton step ---------------------------------------------------------
        # A free chord at a bound whose step points out of the box would be clipped, and the
        # clipped step is in general no descent direction (the line search then stalls):
        # such chords are held at the bound for this step and the step recomputed.
        for j in range(N):
            for k in range(3):
                pin[j, k] = False
        for rnd in range(4):
            for j in range(N):
                for p in range(3):
                    if free[j, p]:
                        acc = Hinv_rhs[j, p, 0]
                        for q in range(3):
                            acc += Hinv_rhs[j, p, 1 + q] * T[q]
                        step[j, p] = -acc
                    else:
                        step[j, p] = 0.0
            if rnd == 3:
                break
            out = False
            for j in range(N):
                for p in range(3):
                    if free[j, p] and ((step[j, p] > 0.0 and b[j, p] >= b_ini - bnd_eps)
                                       or (step[j, p] < 0.0 and b[j, p] <= b_min + bnd_eps)):
                        pin[j, p] = True
                        out = True
            if not out:
                break
            ok, cp2 = _active_set(b, G, H, r, T, mode, Tn, free, pin, Hinv_rhs, prm, stats, ws, iw)
            if not ok:
                return False, it, energy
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
        # largest step keeping every chord in its box (the first bound reached)
        alpha_box = 1e300
        for j in range(N):
            for p in range(3):
                sp_ = step[j, p]
                if sp_ > 0.0:
                    dist = b_ini - b[j, p]
                    if dist > bnd_eps and dist < alpha_box * sp_:
                        alpha_box = dist / sp_
                elif sp_ < 0.0:
                    dist = b[j, p] - b_min
                    if dist > bnd_eps and dist < -alpha_box * sp_:
                        alpha_box = dist / (-sp_)
        # backtracking on the exact merit; trial FK from the tangent prediction. The first trial
        # is the projected (clipped) step; if it fails and clipping was involved, the next trial
        # stops where the first chord reaches its bound (an unclipped Newton direction, which
        # descends), so a chord near its bound cannot stall the search; then halving.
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
                ok, e = module_eval(bt, psit, psi, j, tabs, chir[j], a, l, kappa, True, Gt, Dpt, THt, W)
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
            if ls == 0 and alpha_box < alpha:
                alpha = alpha_box
            else:
                alpha *= 0.5
        if not accepted:
            return False, it, energy
        for j in range(N):
            Ej[j] = Et[j]
            for m in range(12):
                TH[j, m] = THt[j, m]
            for k in range(3):
                b[j, k] = bt[j, k]
                psi[j, k] = psit[j, k]
                Gj[j, k] = Gt[j, k]
                for q in range(3):
                    Dp[j, k, q] = Dpt[j, k, q]
        smax = 0.0
        for j in range(N):
            for k in range(3):
                smax = max(smax, abs(step[j, k]))
        # a small full step: the next iterate may keep this Hessian (chord Newton step)
        reuse_ok = alpha == 1.0 and hit < 0 and smax < H_REUSE_STEP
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
def solve_many_each(b, psi, T, mode, d_from, d_to, s, tabs, chir, prm, conv, iters, energy, stats):
    """:func:`solve_many` with one parameter vector per arm: ``prm`` (B, N_PARAMS).

    Used where arms differ in a physical parameter (the force limit or ``kappa`` of domain
    randomisation); geometry entries must be the same for all arms (``tabs`` is shared)."""
    for i in prange(b.shape[0]):
        c, it, e = solve_one(b[i], psi[i], T[i], mode[i], d_from[i], d_to[i], s[i], tabs, chir, prm[i],
                             stats[i])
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
        W = np.empty((16, 3))
        ps = np.empty((N, 3))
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
                ps[j, q] = psi[i, j, q]
        bi = b[i]
        for j in range(N):
            # FK from the solver's psi (a copy: psi itself is left as it is)
            _fk_solve(bi, ps, j, ps[j, 0], ps[j, 1], ps[j, 2], tabs, chir[j], a, l, W)
            _frame_w(W)
            for r_ in range(3):
                acc = tw[r_]
                for c_ in range(3):
                    acc += Rw[r_, c_] * W[15, c_]
                tn[r_] = acc
                for c_ in range(3):
                    acc2 = 0.0
                    for m in range(3):
                        acc2 += Rw[r_, m] * W[6 + m, c_]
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
