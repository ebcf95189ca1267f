"""Independent slow reference solver of the forward model (``docs/spec/model.md``).

It is written for the test suite and the benchmark only, on purpose without any code from
``origami_ros.model``: it shares no geometry, no parameterisation and no numerics with the fast
model, so that agreement between the two is evidence that both implement the spec.

Parameterisation
----------------
The unknowns are the *poses* of the top joint frames, one per module, each expressed in that
module's bottom joint frame, plus the three tendon shortfalls ``u``::

    x = [w_1, e_1, w_2, e_2, ..., w_N, e_N, u_1, u_2, u_3]      (6 N + 3 unknowns)
    R_j = expm([w_j]_x) Rz(c_j phi),    t_j = [0, 0, h] + e_j

so ``x = 0`` is the straight arm. The vertical links are *not* eliminated: their lengths
``|Q_k - P_k| = a`` are 3 N equality constraints. The chords ``b_k^j = |Q_diag - P_diag|`` are
explicit functions of the pose. The whole quasi-static problem

    minimise    sum_j E^j(pose_j) + F_l sum_k u_k
    subject to  |Q_k - P_k| = a                               (3 N equalities)
                sum_j b_k^j <= N b_ini - d_k + u_k             (3 tendons)
                b_min <= b_k^j <= b_ini                        (6 N)
                u_k >= 0                                       (bounds)

is solved by ``scipy.optimize.minimize(method='SLSQP')`` with analytic gradients and constraint
Jacobians (checked against finite differences in the tests). The equilibrium is the quasi-static
one: the displacements follow the straight path from the start (the straight arm, or an earlier
result) to ``D`` in increments of at most ``steps_mm`` per tendon, each increment warm-started from
the previous solution (a secant predictor); an increment that SLSQP does not finish is split in
halves.

Energy (spec): ``E^j = 1/2 sum_k s_k gamma_k^2 + 1/2 kappa sum_m sigma_m^2``, with
``gamma^2 = 16 asin^2(sqrt(y))``, ``y = (1 - b/b_ini)/2`` (equal to ``(2 arccos(b/b_ini))^2``,
written so that value and gradient are finite at the straight link; for ``b > b_ini``, reached only
inside SLSQP's iterations, the analytic continuation ``-16 asinh^2(sqrt(-y))`` is used), and
``sigma`` the angle (``atan2(|v x f|, v . f)``) between each link's direction and its rest
direction in the frame of the plate the joint sits on: 6 links x 2 ends = 12 joints per module.

Tensions
--------
SLSQP's own multipliers are not used. After convergence the tension is recovered from stationarity
in the pose coordinates: per module, the 6 leg lengths (3 verticals, 3 chords) are local
coordinates of the pose (an octahedral Stewart platform, Jacobian ``A`` 6x6 and regular), so
``grad E + A^T m = 0`` has the unique solution ``m = -A^-T grad E``;
``m[3+k] = nu_k^j = -dE/db_k^j`` is the tension at which chord ``b_k^j`` is in equilibrium. The KKT
conditions then give, for each tendon ``k``:

* ``T_k = F_l`` when the motor stalled (``u_k > 0``);
* ``T_k = 0`` when the tendon is slack (its constraint inactive);
* otherwise ``T_k = nu_k^j`` of the chords strictly inside ``(b_min, b_ini)`` (they all agree at an
  equilibrium; the mean is taken and the spread reported as ``tension_spread``);
* with no interior chord the multiplier is not unique: ``T_k <= nu`` for straight chords,
  ``T_k >= nu`` for chords at ``b_min``; the smallest consistent value ``max(0, nu at b_min)`` is
  reported (0 for a face whose chords are all straight), as the spec asks.

``tendon_displacement`` is the spec's achieved displacement ``N b_ini - sum_j b_k^j`` (the
shortening of face ``k``, also returned as ``face_shortening``); ``motor_displacement`` is
``d_k - u_k``, how far the motor got. They are equal whenever the tendon is taut. A slack tendon's
face can be shortened by the other tendons beyond its command (e.g. 6.9 mm on face 3 for
``D = [90, 90, 0]``, 4 modules of stiffness 0.5); then ``tendon_displacement > d_k``.
"""
from __future__ import annotations

import contextlib
import ctypes
import math
import re

import numpy as np
from scipy.optimize import minimize

# ---------------------------------------------------------------------------------------------
# geometry (spec, "Geometry of one module")
R_JOINT = 17.8979
H = 32.0
PHI = math.radians(10.0)
A_VERT = math.sqrt(2 * R_JOINT ** 2 * (1 - math.cos(PHI)) + H ** 2)
B_INI = math.sqrt(2 * R_JOINT ** 2 * (1 - math.cos(math.radians(120.0) - PHI)) + H ** 2)
B_MIN = 4.0
KAPPA = 0.5
F_LIMIT = 0.15
BASE_OFFSET = 3.5   # world -> module 1 bottom joint frame
STACK_OFFSET = 5.5  # module j top joint frame -> module j+1 bottom joint frame
TIP_OFFSET = 3.5    # module N top joint frame -> tip
SCALE_T = 1.0       # SLSQP variable scaling (see _solve_increment)
SCALE_U = 1.0
SCALE_F = 1.0
FEAS_TOL = 1e-7     # mm: constraint violation accepted at a solution
STAT_TOL = 1e-6     # model units/mm: chord stationarity residual accepted at a solution
POLISH_TOL = 1e-9   # model units/mm: stationarity the final point is polished to (see polish)

_THETA = 2 * np.pi * np.arange(3) / 3
_PTS = R_JOINT * np.stack([np.cos(_THETA), np.sin(_THETA), np.zeros(3)], axis=1)  # (3,3) P_k = Q_k


def _rotz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def module_links(c):
    """Return (lower P index, upper Q index) of the 6 links: verticals 0..2, diagonals 0..2."""
    low = [0, 1, 2]
    up = [0, 1, 2]
    for k in range(3):
        if c > 0:    # counter-clockwise: P_{k+1} - Q_k
            low.append((k + 1) % 3)
            up.append(k)
        else:        # clockwise: P_k - Q_{k+1}
            low.append(k)
            up.append((k + 1) % 3)
    return np.array(low), np.array(up)


# ---------------------------------------------------------------------------------------------
# small vectorised SO(3) helpers

def _skew(w):
    z = np.zeros(w.shape[:-1])
    return np.stack([
        np.stack([z, -w[..., 2], w[..., 1]], -1),
        np.stack([w[..., 2], z, -w[..., 0]], -1),
        np.stack([-w[..., 1], w[..., 0], z], -1)], -2)


def _exp_and_left_jacobian(w):
    """Rotation exp([w]) and left Jacobian J_l(w), batched over the leading axis."""
    th2 = np.einsum('...i,...i->...', w, w)
    th = np.sqrt(th2)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1 - th2 / 6 + th2 ** 2 / 120, np.sin(ths) / ths)          # sin/th
    b = np.where(small, 0.5 - th2 / 24 + th2 ** 2 / 720, (1 - np.cos(ths)) / ths ** 2)
    c = np.where(small, 1 / 6 - th2 / 120 + th2 ** 2 / 5040, (ths - np.sin(ths)) / ths ** 3)
    K = _skew(w)
    K2 = K @ K
    eye = np.eye(3)
    R = eye + a[..., None, None] * K + b[..., None, None] * K2
    J = eye + b[..., None, None] * K + c[..., None, None] * K2
    return R, J


# ---------------------------------------------------------------------------------------------
# fold and joint-bending terms

def _asin_sqrt_over_sqrt(y):
    """h(y) = asin(sqrt y)/sqrt y (y > 0), asinh(sqrt -y)/sqrt -y (y < 0), smooth at 0."""
    y = np.asarray(y, float)
    out = 1 + y / 6 + 3 * y ** 2 / 40
    pos = y > 1e-6
    neg = y < -1e-6
    sp = np.sqrt(np.where(pos, y, 1.0))
    out = np.where(pos, np.arcsin(np.minimum(sp, 1.0)) / sp, out)
    sn = np.sqrt(np.where(neg, -y, 1.0))
    out = np.where(neg, np.arcsinh(sn) / sn, out)
    return out


def fold_sq(b):
    """gamma^2 = (2 arccos(b/b_ini))^2 and d(gamma^2)/db, finite at b = b_ini."""
    y = (1 - b / B_INI) / 2
    hy = _asin_sqrt_over_sqrt(y)
    g = 16 * y * hy ** 2
    dg = -8 * hy / np.sqrt(np.maximum(1 - y, 1e-300)) / B_INI
    return g, dg


def fold_angle(b):
    return 2 * np.arccos(np.clip(b / B_INI, -1.0, 1.0))


def _angle_sq(v, f):
    """Return sigma^2, sigma = angle(v, f) for unit f, and d(sigma^2)/dv (batched)."""
    c = np.einsum('...i,...i->...', v, f)
    perp = v - c[..., None] * f
    s = np.linalg.norm(perp, axis=-1)
    sig = np.arctan2(s, c)
    nv = np.linalg.norm(v, axis=-1)
    tiny = s < 1e-9 * nv
    ratio = np.where(tiny, 1.0 / np.where(c == 0, 1.0, c), sig / np.where(tiny, 1.0, s))
    den = s ** 2 + c ** 2
    grad = (2 / den)[..., None] * ((ratio * c)[..., None] * perp - (sig * s)[..., None] * f)
    return sig ** 2, grad


# ---------------------------------------------------------------------------------------------

class ReferenceModel:
    """Energy, leg lengths and their derivatives for N modules in pose coordinates."""

    def __init__(self, n_modules, S, *, force_limit=F_LIMIT, kappa=KAPPA):
        self.n = int(n_modules)
        S = np.asarray(S, float).reshape(self.n, 3)
        self.S = S
        self.force_limit = float(force_limit)
        self.kappa = float(kappa)
        self.c = np.array([1 if j % 2 == 0 else -1 for j in range(self.n)])   # module 1 is CCW
        self.R0 = np.stack([_rotz(ci * PHI) for ci in self.c])
        self.t0 = np.array([0.0, 0.0, H])
        low, up = zip(*[module_links(ci) for ci in self.c])
        self.low = np.stack(low)      # (N,6)
        self.up = np.stack(up)        # (N,6)
        # rest directions: lower end in the bottom frame, upper end in the top frame
        v0 = self._link_vectors(self.R0, np.broadcast_to(self.t0, (self.n, 3)))[0]
        e0 = v0 / np.linalg.norm(v0, axis=-1, keepdims=True)
        self.f_low = e0
        self.f_up = np.einsum('nji,nmj->nmi', self.R0, e0)   # R0^T e0
        self.nvar = 6 * self.n + 3

    # geometry ---------------------------------------------------------------------------------
    def _link_vectors(self, R, t):
        Qw = np.einsum('nij,kj->nki', R, _PTS)                 # R Q_k  (N,3,3)
        RQ = np.take_along_axis(Qw, self.up[..., None], axis=1)          # (N,6,3)
        P = _PTS[self.low]                                                 # (N,6,3)
        v = RQ + t[:, None, :] - P
        return v, RQ, P

    def unpack(self, x):
        n = self.n
        p = x[:6 * n].reshape(n, 6)
        w, e = p[:, :3], p[:, 3:]
        Rw, J = _exp_and_left_jacobian(w)
        R = Rw @ self.R0
        t = self.t0 + e
        return R, t, J, x[6 * n:]

    def evaluate(self, x):
        """Evaluate the energies and leg lengths of all modules with their x-derivatives.

        Returns energy per module, its gradient (N,6) in x-coordinates, leg lengths (N,6) and
        their x-Jacobian (N,6,6); legs 0..2 vertical, 3..5 diagonal on faces 1..3.
        """
        R, t, J, _ = self.unpack(x)
        v, RQ, P = self._link_vectors(R, t)
        L = np.linalg.norm(v, axis=-1)
        # leg lengths: dL = (v/L).dv, dv = -[RQ]x dphi + dt
        gv = v / L[..., None]
        dL_dphi = np.cross(RQ, gv)
        dL = np.concatenate([dL_dphi, gv], axis=-1)             # (N,6,6) w.r.t. (dphi, dt)
        # fold energy of the diagonals
        g2, dg2 = fold_sq(L[:, 3:])
        E = 0.5 * np.sum(self.S * g2, axis=1)
        gE = 0.5 * np.einsum('nk,nk,nki->ni', self.S, dg2, dL[:, 3:, :])
        # lower-end joints: angle(v, f_low) in the bottom frame
        s2, gs = _angle_sq(v, self.f_low)
        E = E + 0.5 * self.kappa * s2.sum(axis=1)
        gE = gE + 0.5 * self.kappa * np.concatenate(
            [np.cross(RQ, gs).sum(1), gs.sum(1)], axis=-1)
        # upper-end joints: angle(R^T v, f_up) in the top frame; R^T v = Q + R^T (t - P)
        vt = np.einsum('nji,nmj->nmi', R, v)
        s2u, gsu = _angle_sq(vt, self.f_up)
        Rg = np.einsum('nij,nmj->nmi', R, gsu)
        tp = t[:, None, :] - P
        E = E + 0.5 * self.kappa * s2u.sum(axis=1)
        gE = gE + 0.5 * self.kappa * np.concatenate(
            [np.cross(Rg, tp).sum(1), Rg.sum(1)], axis=-1)
        # chain rule dphi = J_l dw
        JT = np.swapaxes(J, -1, -2)
        gE_x = np.concatenate([np.einsum('nij,nj->ni', JT, gE[:, :3]), gE[:, 3:]], axis=-1)
        dL_x = np.concatenate([np.einsum('nmj,nji->nmi', dL[..., :3], J), dL[..., 3:]], axis=-1)
        return dict(E=E, gE=gE_x, L=L, dL=dL_x, gE_phi=gE, dL_phi=dL, R=R, t=t)

    # kinematics -------------------------------------------------------------------------------
    def frames(self, x):
        """World transforms of the bottom and top joint frames of every module and of the tip."""
        R, t, _, _ = self.unpack(x)
        T = np.eye(4)
        T[2, 3] = BASE_OFFSET
        lift = np.eye(4)
        lift[2, 3] = STACK_OFFSET
        bottoms, tops = [], []
        for j in range(self.n):
            bottoms.append(T.copy())
            M = np.eye(4)
            M[:3, :3] = R[j]
            M[:3, 3] = t[j]
            T = T @ M
            tops.append(T.copy())
            T = T @ lift
        tip = tops[-1].copy()
        tip[:3, 3] += tip[:3, 2] * TIP_OFFSET
        return np.array(bottoms), np.array(tops), tip


_BLAS_THREAD_SYMBOLS = [
    ('scipy_openblas_get_num_threads64_', 'scipy_openblas_set_num_threads64_'),
    ('scipy_openblas_get_num_threads', 'scipy_openblas_set_num_threads'),
    ('openblas_get_num_threads64_', 'openblas_set_num_threads64_'),
    ('openblas_get_num_threads', 'openblas_set_num_threads'),
]


@contextlib.contextmanager
def single_threaded_blas():
    """Run the block with every loaded OpenBLAS limited to one thread, then restore its setting.

    SLSQP works on matrices of a few dozen rows, for which OpenBLAS's threads only cost time (about
    5x on the shared 2-core machine when ``OPENBLAS_NUM_THREADS`` is not set). This is what
    threadpoolctl does, without the dependency; where the libraries cannot be found it does
    nothing.
    """
    restore = []
    try:
        try:
            with open('/proc/self/maps') as fh:
                paths = sorted(set(re.findall(r'(/\S*openblas\S*\.so\S*)', fh.read())))
        except OSError:
            paths = []
        for path in paths:
            try:
                lib = ctypes.CDLL(path)
            except OSError:
                continue
            for get_name, set_name in _BLAS_THREAD_SYMBOLS:
                getter = getattr(lib, get_name, None)
                setter = getattr(lib, set_name, None)
                if getter is None or setter is None:
                    continue
                getter.restype = ctypes.c_int
                setter.argtypes = [ctypes.c_int]
                old = getter()
                if old != 1:
                    setter(1)
                    restore.append((setter, old))
                break
    except Exception:   # pragma: no cover - best effort only
        pass
    try:
        yield
    finally:
        for setter, old in restore:
            setter(old)


class _Cache:
    def __init__(self, model):
        self.model = model
        self.key = None
        self.val = None

    def __call__(self, x):
        k = x.tobytes()
        if k != self.key:
            self.val = self.model.evaluate(x)
            self.key = k
        return self.val


def _block_jac(model, dL, rows):
    """Dense (N*len(rows), 6N+3) Jacobian of the leg lengths in ``rows`` (module-major)."""
    n = model.n
    out = np.zeros((n, len(rows), model.nvar))
    for j in range(n):
        out[j, :, 6 * j:6 * j + 6] = dL[j, rows, :]
    return out.reshape(n * len(rows), model.nvar)


def _solve_increment(model, cache, x0, d, *, ftol, maxiter, scale_t=SCALE_T, scale_u=SCALE_U,
                     scale_f=SCALE_F):
    """One SLSQP solve of the whole problem at displacements ``d``, warm-started at ``x0``.

    SLSQP sees scaled unknowns ``z = x / scale`` (rotations in rad, translations and shortfalls in
    units of ``scale_t``/``scale_u`` mm) and the objective times ``scale_f``. Its quasi-Newton
    Hessian restarts from the identity at every increment; the defaults (all 1) needed the fewest
    iterations of the scalings tried (0.03..10). The scaling changes nothing in the solution.
    """
    n = model.n
    Fl = model.force_limit
    sc = np.concatenate([np.tile([1.0, 1.0, 1.0, scale_t, scale_t, scale_t], n),
                         np.full(3, scale_u)])

    def fun(z):
        x = z * sc
        return scale_f * (cache(x)['E'].sum() + Fl * x[6 * n:].sum())

    def jac(z):
        x = z * sc
        g = np.zeros(model.nvar)
        g[:6 * n] = cache(x)['gE'].ravel()
        g[6 * n:] = Fl
        return scale_f * g * sc

    def c_eq(z):
        return (cache(z * sc)['L'][:, :3] - A_VERT).ravel()

    def j_eq(z):
        return _block_jac(model, cache(z * sc)['dL'], [0, 1, 2]) * sc

    def c_in(z):
        x = z * sc
        b = cache(x)['L'][:, 3:]
        u = x[6 * n:]
        tendon = n * B_INI - d + u - b.sum(axis=0)
        return np.concatenate([tendon, (B_INI - b).ravel(), (b - B_MIN).ravel()])

    def j_in(z):
        ev = cache(z * sc)
        Jb = _block_jac(model, ev['dL'], [3, 4, 5])           # rows (j, k)
        Jt = -Jb.reshape(n, 3, model.nvar).sum(axis=0)
        Jt[:, 6 * n:] = np.eye(3)
        return np.concatenate([Jt, -Jb, Jb]) * sc

    bounds = [(None, None)] * (6 * n) + [(0.0, None)] * 3
    res = minimize(fun, x0 / sc, jac=jac, method='SLSQP', bounds=bounds,
                   constraints=[{'type': 'eq', 'fun': c_eq, 'jac': j_eq},
                                {'type': 'ineq', 'fun': c_in, 'jac': j_in}],
                   options={'ftol': ftol, 'maxiter': maxiter})
    res.x = res.x * sc
    return res


def _tensions(model, ev, x, d, tol_b=1e-6, tol_u=1e-6, tol_slack=1e-5):
    """Tendon tensions from stationarity in the pose coordinates (see the module docstring)."""
    n = model.n
    Fl = model.force_limit
    A = ev['dL_phi']                          # (N,6 legs,6 pose)
    gE = ev['gE_phi']                         # (N,6)
    m = -np.linalg.solve(np.swapaxes(A, -1, -2), gE[..., None])[..., 0]    # (N,6)
    nu = m[:, 3:]                             # (N,3): chord force at equilibrium
    b = ev['L'][:, 3:]
    u = x[6 * n:]
    slack = n * B_INI - d + u - b.sum(axis=0)
    T = np.zeros(3)
    spread = np.zeros(3)
    for k in range(3):
        interior = (b[:, k] > B_MIN + tol_b) & (b[:, k] < B_INI - tol_b)
        if u[k] > tol_u:
            T[k] = Fl
        elif slack[k] > tol_slack:
            T[k] = 0.0
        elif interior.any():
            T[k] = nu[interior, k].mean()
        else:
            at_min = b[:, k] <= B_MIN + tol_b
            T[k] = max(0.0, nu[at_min, k].max()) if at_min.any() else 0.0
        if interior.any():
            spread[k] = np.ptp(nu[interior, k])
        T[k] = min(max(T[k], 0.0), Fl)
    # KKT residual of the chord conditions: nu = T inside, nu >= T straight, nu <= T at b_min
    straight = b >= B_INI - tol_b
    at_min = b <= B_MIN + tol_b
    viol = np.where(straight, np.maximum(0.0, T - nu),
                    np.where(at_min, np.maximum(0.0, nu - T), np.abs(nu - T)))
    return T, nu, spread, float(viol.max())


def kkt_residuals(model, x, d, ev=None):
    """Return the (feasibility, stationarity) KKT residuals at ``x`` for displacements ``d``.

    Feasibility (mm): largest violation of the vertical lengths, chord bounds, tendon constraints
    and ``u >= 0``. Stationarity (model units per mm): largest violation of the chord conditions
    given the tensions of ``_tensions`` (stationarity in the pose is exact by construction of the
    chord forces, see the module docstring).
    """
    ev = model.evaluate(x) if ev is None else ev
    n = model.n
    b = ev['L'][:, 3:]
    u = x[6 * n:]
    slack = n * B_INI - d + u - b.sum(axis=0)
    feas = max(np.abs(ev['L'][:, :3] - A_VERT).max(), np.maximum(b - B_INI, 0).max(),
               np.maximum(B_MIN - b, 0).max(), np.maximum(-slack, 0).max(),
               np.maximum(-u, 0).max())
    stat = _tensions(model, ev, x, d)[3]
    return float(feas), float(stat)


def reference_solve(n_modules, D, S, *, force_limit=F_LIMIT, steps_mm=2.0, start=None,
                    ftol=1e-13, maxiter=500, predictor=True, polish=True, return_path=False):
    """Quasi-static equilibrium for tendon displacements ``D`` (3,) mm and stiffnesses ``S`` (3N,).

    Follows ``D0 + t (D - D0)``, ``t`` from 0 to 1, in increments of at most ``steps_mm`` per
    tendon, from the straight arm (``D0 = 0``) or from ``start``, an earlier result of this
    function for the same design (``D0 = start['command']``). With ``predictor`` each increment
    starts from the secant extrapolation of the last two solutions (an increment that fails
    restarts from the last solution, in halves). With ``polish`` a final point whose stationarity
    residual exceeds ``POLISH_TOL`` is re-solved from the previous increment's solution.

    Returns a dict with 'tip_position' (3,) mm (world), 'tip_rotation' (3,3), 'chords' (N,3),
    'vsj_angles' (N,3), 'tendon_displacement' (3,) achieved ``N b_ini - sum_j b``
    (= 'face_shortening'),
    'motor_displacement' (3,) ``d - u``, 'tendon_tension' (3,), 'shortfall' (3,) ``u``,
    'energy', 'plate_poses' (N+1,4,4), 'vertical_lengths' (N,3), 'converged', 'iterations',
    'tension_spread' (3,), 'chord_forces' (N,3) (``-dE/db``), 'kkt_residual' (largest violation of
    the chord stationarity conditions given the tensions), 'feasibility_residual' (mm),
    'command' (D) and 'x' (the unknowns). ``converged`` is False when an increment still failed
    after 6 halvings or the final point misses ``FEAS_TOL`` / ``STAT_TOL``.
    """
    with single_threaded_blas():
        return _reference_solve(n_modules, D, S, force_limit=force_limit, steps_mm=steps_mm,
                                start=start, ftol=ftol, maxiter=maxiter, predictor=predictor,
                                polish=polish, return_path=return_path)


def _reference_solve(n_modules, D, S, *, force_limit, steps_mm, start, ftol, maxiter, predictor,
                     polish, return_path):
    D = np.asarray(D, float).reshape(3)
    n = int(n_modules)
    model = ReferenceModel(n, S, force_limit=force_limit)
    cache = _Cache(model)
    if start is None:
        x = np.zeros(model.nvar)
        D0 = np.zeros(3)
    else:
        x = np.array(start['x'], float)
        D0 = np.asarray(start['command'], float)
    n_inc = max(1, int(math.ceil(np.max(np.abs(D - D0)) / steps_mm - 1e-12)))
    ok = True
    iters = 0
    path = []

    def advance(x, guess, t_from, t_to, depth):
        nonlocal ok, iters
        res = _solve_increment(model, cache, guess, D0 + t_to * (D - D0), ftol=ftol,
                               maxiter=maxiter)
        iters += res.nit
        good = res.success
        if not good and res.status in (8, 9):
            # "positive directional derivative in line search" (8) is how SLSQP reports that it
            # cannot improve on a point that is optimal to rounding (ftol is very tight); accept
            # such a point, and one at the iteration limit (9), when it satisfies the KKT
            # conditions by our own independent check
            feas, stat = kkt_residuals(model, res.x, D0 + t_to * (D - D0))
            good = feas < FEAS_TOL and stat < STAT_TOL
        if not good and depth < 6:
            tm = 0.5 * (t_from + t_to)
            x = advance(x, x, t_from, tm, depth + 1)
            return advance(x, x, tm, t_to, depth + 1)
        if not good:
            ok = False
        return res.x

    x_prev = None
    for i in range(n_inc):
        t_from, t_to = i / n_inc, (i + 1) / n_inc
        guess = x
        if predictor and x_prev is not None:
            guess = 2 * x - x_prev            # secant predictor along the path
            guess[6 * n:] = np.maximum(guess[6 * n:], 0.0)
        x_prev, x = x, advance(x, guess, t_from, t_to, 0)
        if return_path:
            path.append(x.copy())

    # polish: SLSQP's ftol test can stop a well-predicted increment early (stationarity residuals
    # of ~1e-7 and tip errors of ~1e-4 mm were seen with the predictor). Re-solve the last
    # increment from the previous solution instead of the prediction (a start far enough away for
    # SLSQP to converge fully), and keep whichever end point satisfies the KKT conditions better.
    if polish and x_prev is not None:
        feas, stat = kkt_residuals(model, x, D)
        if feas > 1e-9 or stat > POLISH_TOL:
            res = _solve_increment(model, cache, x_prev, D, ftol=ftol, maxiter=maxiter)
            iters += res.nit
            f2, s2 = kkt_residuals(model, res.x, D)
            if f2 < FEAS_TOL and s2 < stat and np.abs(res.x - x).max() < 1e-2:
                x = res.x

    ev = model.evaluate(x)
    bottoms, tops, tip = model.frames(x)
    poses = [np.eye(4)]
    for top in tops:
        P = top.copy()
        P[:3, 3] += P[:3, 2] * 2.0        # plate pose: top joint frame lifted 2 mm
        poses.append(P)
    chords = ev['L'][:, 3:].copy()
    u = x[6 * n:].copy()
    T, nu, spread, kkt = _tensions(model, ev, x, D)
    feas, _ = kkt_residuals(model, x, D, ev)
    ok = ok and feas < FEAS_TOL and kkt < STAT_TOL
    out = dict(
        tip_position=tip[:3, 3].copy(), tip_rotation=tip[:3, :3].copy(), chords=chords,
        vsj_angles=fold_angle(chords), tendon_displacement=n * B_INI - chords.sum(axis=0),
        face_shortening=n * B_INI - chords.sum(axis=0), motor_displacement=D - u,
        tendon_tension=T, shortfall=u,
        energy=float(ev['E'].sum()), plate_poses=np.array(poses),
        vertical_lengths=ev['L'][:, :3].copy(), converged=bool(ok), iterations=iters,
        tension_spread=spread, chord_forces=nu, kkt_residual=kkt, feasibility_residual=feas,
        command=D.copy(), x=x)
    if return_path:
        out['path'] = np.array(path)
    return out
