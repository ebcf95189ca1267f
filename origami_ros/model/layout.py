"""Packed arrays shared by :class:`~origami_ros.model.forward.ForwardModel` and the kernels.

numba kernels take plain float arrays; this module is the one place that says what is where in
them, and it also holds the functions that fill them, so layout and packing cannot drift apart:

- ``prm`` (``N_PARAMS``,): model and solver parameters, offsets ``P_*``, filled by
  :func:`pack_params` from a :class:`~origami_ros.model.params.ModelParams`.
- ``tabs`` (2, ``TAB_LEN``): constant geometry of a counter-clockwise (row 0) and a clockwise
  (row 1) module, offsets ``T_*``, filled by :func:`chirality_table`.
- :class:`Arm`: ``tabs``, the chirality row of every module and ``prm``, from :func:`pack_arm`.
- Work arrays of the module kernels, rows ``W_*`` (FK and gradient, (``W_ROWS``, 3)) and
  ``X_*`` (Hessian, (``X_ROWS``, 3), its first ``W_ROWS`` rows laid out as ``W``).
- ``lin`` (N, ``L_LEN``): what the gradient pass leaves per module for the line search, the
  tangent prediction and the Hessian (offsets ``L_*``); a solver state carries it with the key
  it belongs to (N, ``K_LEN``; offsets ``K_*`` after the ``L_LEN`` columns).

Indices into 3-vectors stored in rows are ``[row + k, i]`` (point or vector ``k``, coordinate
``i``); flattened 3x3 blocks in ``tabs`` and ``lin`` are row-major (``off + 3 k + i``).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .params import ModelParams

# LLVM fast-math flags of every compiled model kernel (``@njit(fastmath=FASTMATH)``, each kernel
# names them itself: numba lets a kernel that sets none inherit its caller's, so a kernel shared
# with code outside the model would compile differently by who calls it first). 'contract':
# a * b + c may become one fused multiply-add (one rounding instead of two); 'arcp': x / y may
# become x * (1 / y), so a divisor used several times is inverted once. Neither assumes
# anything about NaN, infinity or signed zeros, so every check on them stays; results move in
# their last bits only (decision record "The model kernels compile with FMA contraction and
# reciprocal division" in docs/decisions.md). The carried joint terms and frames (below) are
# still the recomputed numbers bit for bit, but now because LLVM fuses both inlined copies of a
# formula alike, not by construction: test/unit/test_model_carry.py and test_warm_batch.py
# would see it if a change made them differ (with 'reassoc' they did). Not 'reassoc' (also
# measured slower), 'nsz' (no faster), 'nnan' / 'ninf' (the kernels test for both), 'afn'.
# numba keys a kernel's cache by its own file, not by these flags: after changing them, delete
# the caches (find origami_ros -name '*.nb[ic]' -delete).
FASTMATH = {'contract', 'arcp'}

# ---------------------------------------------------------------------------------------------
# parameter vector prm
# ---------------------------------------------------------------------------------------------
P_R = 0        # circumradius r of the joint triangle, mm
P_H = 1        # joint-plane distance h at rest, mm
P_PHI = 2      # pre-twist phi, rad
P_A = 3        # vertical link length a, mm
P_BINI = 4     # straight chord b_ini, mm
P_BMIN = 5     # smallest chord b_min, mm
P_KAPPA = 6    # spherical-joint stiffness kappa
P_FL = 7       # motor force limit F_l, model units per mm
P_L = 8        # side l of the joint triangle, mm
P_SUB = 9      # continuation increment, mm per tendon
P_MAXIT = 10   # Newton iterations per increment
P_TOLK = 11    # stationarity tolerance
P_TOLF = 12    # tendon feasibility tolerance, mm
P_BASE = 13    # world frame to module 1's bottom joint frame, mm
P_STACK = 14   # module j top joint frame to module j+1 bottom joint frame, mm
P_TIP = 15     # last top joint frame to the tip, mm
P_PLATE = 16   # top joint frame to its plate's pose (protrusion), mm
N_PARAMS = 17


def pack_params(p: ModelParams) -> np.ndarray:
    """The parameter vector of the kernels.

    Args:
        p: model parameters (lengths mm, angles rad).

    Returns:
        ``prm`` (N_PARAMS,) float64, laid out by the ``P_*`` offsets.
    """
    prm = np.empty(N_PARAMS, dtype=np.float64)
    prm[P_R] = p.r
    prm[P_H] = p.h
    prm[P_PHI] = p.phi
    prm[P_A] = p.a
    prm[P_BINI] = p.b_ini
    prm[P_BMIN] = p.b_min
    prm[P_KAPPA] = p.kappa
    prm[P_FL] = p.force_limit
    prm[P_L] = p.l
    prm[P_SUB] = p.solver.substep_mm
    prm[P_MAXIT] = p.solver.max_iter
    prm[P_TOLK] = p.solver.tol_kkt
    prm[P_TOLF] = p.solver.tol_feas
    prm[P_BASE] = p.base_offset
    prm[P_STACK] = p.stack_offset
    prm[P_TIP] = p.tip_offset
    prm[P_PLATE] = p.protrusion
    return prm


# ---------------------------------------------------------------------------------------------
# chirality table tabs[c]
# ---------------------------------------------------------------------------------------------
T_P = 0           # (3, 3) bottom joint points P_k in the bottom joint frame, mm
T_E = 9           # (3, 3) unit axis e_k of the circle of Q_k (from P_k to its partner)
T_W = 18          # (3, 3) w_k = z x e_k: the circle's in-plane radial direction at psi = 0
T_PSI_REST = 27   # (3,) circle angles psi_k of the rest shape, rad
T_PARTNER = 30    # (3,) bottom point tied to Q_k by its diagonal
T_CHORD = 33      # (3,) face (chord index) of Q_k's diagonal
T_LOW = 36        # (6,) lower end (bottom point) of link m: 0-2 vertical k, 3-5 diagonal face k
T_UP = 42         # (6,) upper end (top point) of link m
T_U0 = 48         # (6, 3) rest direction of link m in the bottom joint frame
T_U0TOP = 66      # (6, 3) the same in the top joint frame (R0^T u0)
TAB_LEN = 84

CCW = 0           # tabs row of a counter-clockwise (odd) module
CW = 1            # tabs row of a clockwise (even) module


def chirality_table(p: ModelParams, c: int) -> np.ndarray:
    """Constant geometry of a module with chirality ``c``.

    Args:
        p: model parameters.
        c: +1 for a counter-clockwise module, -1 for a clockwise one.

    Returns:
        ``tab`` (TAB_LEN,) float64, laid out by the ``T_*`` offsets.
    """
    r, h, phi, a, b_ini, l = p.r, p.h, p.phi, p.a, p.b_ini, p.l
    th = 2 * np.pi * np.arange(3) / 3
    P = np.stack([r * np.cos(th), r * np.sin(th), np.zeros(3)], 1)
    R0 = np.array([[np.cos(c * phi), -np.sin(c * phi), 0],
                   [np.sin(c * phi), np.cos(c * phi), 0], [0, 0, 1.0]])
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
    low = np.concatenate([np.arange(3), diag_low])
    up = np.concatenate([np.arange(3), diag_up])
    U0 = Qrest[up] - P[low]
    U0 /= np.linalg.norm(U0, axis=1, keepdims=True)
    U0top = U0 @ R0           # rows: R0^T u0
    tab = np.empty(TAB_LEN)
    tab[T_P:T_P + 9] = P.ravel()
    tab[T_E:T_E + 9] = E.ravel()
    tab[T_W:T_W + 9] = W.ravel()
    tab[T_PSI_REST:T_PSI_REST + 3] = psi_rest
    tab[T_PARTNER:T_PARTNER + 3] = partner
    tab[T_CHORD:T_CHORD + 3] = chord_of
    tab[T_LOW:T_LOW + 6] = low
    tab[T_UP:T_UP + 6] = up
    tab[T_U0:T_U0 + 18] = U0.ravel()
    tab[T_U0TOP:T_U0TOP + 18] = U0top.ravel()
    return tab


class Arm(NamedTuple):
    """Everything constant about an arm that the kernels read (one argument instead of three).

    Attributes:
        tabs: (2, TAB_LEN) chirality tables, row ``CCW`` and row ``CW``.
        chir: (N,) int64 tabs row of every module (module j = 1..N: odd CCW, even CW).
        prm: (N_PARAMS,) parameter vector.
    """

    tabs: np.ndarray
    chir: np.ndarray
    prm: np.ndarray


def pack_arm(p: ModelParams, n_modules: int) -> Arm:
    """The packed constants of an ``n_modules`` arm with parameters ``p``."""
    tabs = np.stack([chirality_table(p, +1), chirality_table(p, -1)])
    chir = np.array([CCW if j % 2 == 0 else CW for j in range(n_modules)], dtype=np.int64)
    return Arm(tabs, chir, pack_params(p))


def rest_angles(arm: Arm) -> np.ndarray:
    """FK circle angles psi (N, 3) of the straight arm."""
    return np.stack([arm.tabs[c, T_PSI_REST:T_PSI_REST + 3] for c in arm.chir])


# ---------------------------------------------------------------------------------------------
# work arrays of the module kernels (rows of 3-vectors)
# ---------------------------------------------------------------------------------------------
W_Q = 0        # 3 rows: top joint points Q_k in the module's bottom joint frame
W_DQ = 3       # 3 rows: dQ_k / dpsi_k
W_R = 6        # 3 rows: top joint frame R (W[W_R + i, col]: columns x, y, z)
W_C = 9        # 3 rows: C_k = dQ_k / dbeta_k at fixed psi_k (beta_k: Q_k's own chord)
W_F = 12       # 3 rows: link terms Gam_k of dE/dQ_k, then the forces f_k on Q_k
W_O = 15       # 1 row: top joint frame origin o (centroid of the Q_k)
W_JINV = 16    # 3 rows: inverse of the (halved) FK Jacobian F_psi
W_DPSI = 19    # 3 rows: FK sensitivity d psi_k / d beta_q (beta_q: Q_q's chord)
W_PHI = 22     # 1 row: phi_k = f_k . dQ_k / dpsi_k (force along each circle)
W_PSC = 23     # 1 row: f_k . C_k (force along each chord at fixed psi)
W_ROWS = 24

X_V = W_ROWS          # 3 rows: unit radial direction v_k of Q_k on its circle
X_QD = X_V + 3        # 9 rows [3 j + k]: tangent of Q_k along direction j
X_DQD = X_QD + 9      # 9 rows: tangent of dQ_k / dpsi_k
X_CD = X_DQD + 9      # 9 rows: tangent of C_k
X_GD = X_CD + 9       # 9 rows: tangent of Gam_k, then of the force f_k
X_WD = X_GD + 9       # 3 rows [j]: twist of the top frame along direction j
X_OD = X_WD + 3       # 3 rows: tangent of the centroid o, then of phi_k (per direction)
X_TD = X_OD + 3       # 3 rows: tangent of the torque tau, then of tau'
X_SC = X_TD + 3       # 3 rows [k]: (drho / dbeta, d2rho / dbeta2, rho) of Q_k's circle
X_TAU = X_SC + 3      # 1 row: torque tau of the upper-end rest directions
X_TP = X_TAU + 1      # 1 row: tau' = M^-1 tau
X_ROWS = X_TP + 1

# ---------------------------------------------------------------------------------------------
# per-module linearisation lin[j] left by the gradient pass
# ---------------------------------------------------------------------------------------------
L_E = 0        # spherical-joint energy of the module
L_G = 1        # (3,) its gradient in the module's chords (face order)
L_DP = 4       # (3, 3) FK sensitivity d psi_k / d b_q (q in face order)
L_TH = 13      # (12,) joint angles: 2 m lower end, 2 m + 1 upper end of link m
L_LEN = 25

# ---------------------------------------------------------------------------------------------
# the linearisation carried by a solver state (State.lin, Equilibrium.joint_terms): lin's L_LEN
# columns and the key they belong to. A Newton solve starting at chords and FK angles equal to a
# row's key (same parameters, same chirality) takes that row as its start point's FK, energy and
# gradient instead of evaluating them again: the same numbers, since the FK at an FK solution
# returns at once. A state whose chords were edited (e.g. by the command guard's corrector) no
# longer matches its key and is evaluated as before.
# ---------------------------------------------------------------------------------------------
K_OK = L_LEN       # 1.0 when the row's L_LEN columns are the terms at its key (0: none)
K_CHIR = K_OK + 1  # the module's chirality row
K_B = K_CHIR + 1   # (3,) the module's chords
K_PSI = K_B + 3    # (3,) its FK angles
K_PRM = K_PSI + 3  # (len(KEY_PRM),) the parameters the joint terms depend on
KEY_PRM = (P_R, P_H, P_PHI, P_A, P_BINI, P_KAPPA, P_L)
K_LEN = K_PRM + len(KEY_PRM)

# ---------------------------------------------------------------------------------------------
# the circle points and top frame carried by a solver state (State.frm, Equilibrium.joint_frames):
# a module's work-array rows W_Q, W_DQ, W_R, W_O at the end of a converged Newton solve, with the
# chords and FK angles they belong to. A solve whose start row is carried (lin's key, K_*) and
# whose chords and angles equal this key copies them into the module's work array, so its first
# Hessian does not compute them again (the same numbers: circle_points and top_frame of the same
# chords and angles under the same parameters and chirality, which lin's key holds).
# ---------------------------------------------------------------------------------------------
F_OK = 0           # 1.0 when the row holds the rows at its key (0: none)
F_B = 1            # (3,) the module's chords
F_PSI = F_B + 3    # (3,) its FK angles
F_QR = F_PSI + 3   # (9, 3) flattened: work-array rows W_Q, W_DQ, W_R (rows 0-8)
F_O = F_QR + 27    # (3,) work-array row W_O
F_LEN = F_O + 3
