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

FD_H = 1e-4          # mm, finite-difference step of the spherical-joint term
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
def module_fk_work(bm, psi, tab, a, l, Q, dQ):
    """Solve the module's FK in place (``psi`` updated, ``Q`` filled); allocation-free.

    Returns False (psi restored) when the FK does not converge, the circles do not exist,
    or the solution jumped more than ``FK_MAX_JUMP`` (another assembly mode)."""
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
            if (abs(psi[0] - p0) > FK_MAX_JUMP or abs(psi[1] - p1) > FK_MAX_JUMP
                    or abs(psi[2] - p2) > FK_MAX_JUMP):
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
def _chol_solve_shift(Hm, rhs_cols, ncols, out):
    """Solve (Hm + delta I) X = rhs for a 3x3 symmetric Hm, with the smallest delta in
    {0, 1e-8, 1e-6, ...} x scale that makes it positive definite (modified Cholesky)."""
    scale = max(abs(Hm[0, 0]), abs(Hm[1, 1]), abs(Hm[2, 2]), 1e-12)
    delta = 0.0
    L = np.zeros((3, 3))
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
        y = np.empty(3)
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
def _small_solve(M, rhs, idx, n, out):
    """Solve M[idx,idx] x = rhs[idx] for n <= 3 selected rows (Gaussian elimination).
    Returns False when singular."""
    A = np.zeros((3, 4))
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


# ---------------------------------------------------------------------------
# equilibrium at one displacement (active-set Newton)
# ---------------------------------------------------------------------------
@njit(cache=True)
def newton_equilibrium(b, psi, T, mode, s, d, tabs, chir, prm, max_iter, stats):
    """Equilibrium at displacements ``d`` from the nearby state (b, psi, T, mode), in place.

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
    G = np.zeros((N, 3))
    H = np.zeros((N, 3, 3))
    free = np.zeros((N, 3), dtype=np.bool_)
    X = np.zeros((3, 4))
    Hinv_rhs = np.zeros((N, 3, 4))
    Gj = np.zeros(3)
    Hj = np.zeros((3, 3))
    Hm = np.zeros((3, 3))
    rhs = np.zeros((3, 4))
    step = np.zeros((N, 3))
    bt = np.zeros((N, 3))
    psit = np.zeros((N, 3))
    Tn = np.zeros(3)
    energy = 0.0
    # make the state consistent
    ok, energy = arm_energy(b, psi, s, tabs, chir, prm)
    if not ok:
        return False, 0, 0.0
    for it in range(max_iter):
        # ---- derivatives ---------------------------------------------------
        energy = 0.0
        for j in range(N):
            ok, ej = joint_derivs(b[j], psi[j], tabs[chir[j]], a, l, kappa, Gj, Hj)
            if not ok:
                return False, it, energy
            energy += ej
            for k in range(3):
                g2, d1, d2 = gamma_sq_derivs(b[j, k], b_ini)
                energy += 0.5 * s[j, k] * g2
                G[j, k] = Gj[k] + 0.5 * s[j, k] * d1
                for q in range(3):
                    H[j, k, q] = Hj[k, q]
                H[j, k, k] += 0.5 * s[j, k] * d2
        r = np.empty(3)
        for k in range(3):
            r[k] = -cvec[k]
            for j in range(N):
                r[k] += b[j, k]
        # ---- active set / tendon modes: a few passes until consistent ------------
        for k in range(3):
            Tn[k] = T[k]
        converged_pass = False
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
                _chol_solve_shift(Hm, rhs, 4, X)
                for p in range(3):
                    for q in range(4):
                        Hinv_rhs[j, p, q] = X[p, q]
            # Schur complement M = A H^-1 A^T (diagonal in face blocks per module, summed), q = A H^-1 G
            M = np.zeros((3, 3))
            qv = np.zeros(3)
            nfree = np.zeros(3, dtype=np.int64)
            for j in range(N):
                for k in range(3):
                    if free[j, k]:
                        nfree[k] += 1
                    qv[k] += Hinv_rhs[j, k, 0]
                    for m2 in range(3):
                        M[k, m2] += Hinv_rhs[j, k, 1 + m2]
            # taut tendons: M_tt T_t = r_t - q_t - M_tf T_f
            idx = np.zeros(3, dtype=np.int64)
            nt = 0
            rhs3 = np.zeros(3)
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
                if not _small_solve(M, rhs3, idx, nt, Tn):
                    return False, it, energy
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
                converged_pass = True
                break
        for k in range(3):
            if mode[k] == TAUT:
                Tn[k] = min(max(Tn[k], 0.0), Fl)
            T[k] = Tn[k]
        # ---- KKT check at the current point -----------------------------------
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
        # backtracking on the exact merit
        m0 = _merit(energy, b, cvec, Fl)
        alpha = alpha_max
        accepted = False
        for ls in range(30):
            stats[0] += 1
            for j in range(N):
                for k in range(3):
                    v = b[j, k] + alpha * step[j, k]
                    bt[j, k] = min(max(v, b_min), b_ini)
                    psit[j, k] = psi[j, k]
            ok, et = arm_energy(bt, psit, s, tabs, chir, prm)
            if ok and _merit(et, bt, cvec, Fl) <= m0 + 1e-12 * (1.0 + abs(m0)):
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            return False, it, energy
        smax = 0.0
        clipped = False
        for j in range(N):
            for k in range(3):
                smax = max(smax, abs(step[j, k]))
                if bt[j, k] != b[j, k] + step[j, k]:
                    clipped = True
                b[j, k] = bt[j, k]
                psi[j, k] = psit[j, k]
        if hit >= 0 and alpha == alpha_max:
            mode[hit] = TAUT
        elif converged_pass and alpha == 1.0 and not clipped and smax < STEP_TOL:
            # a full, unclipped Newton step this small leaves a KKT residual of order
            # |H| smax^2 + (FD Hessian error ~1e-5) |H| smax, far below tol_kkt: done,
            # without spending another derivative evaluation to confirm it
            return True, it + 1, et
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
