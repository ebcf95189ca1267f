"""Geometry of a module's six links shared by the spherical-joint gradient and Hessian (numba).

Inlined helpers of :func:`~origami_ros.model.energy.joint_eval` and
:func:`~origami_ros.model.hessian.joint_hessian`: a link's direction and rest directions,
cross and dot products of unit vectors, ``theta / sin theta`` and its derivative.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .layout import FASTMATH, T_LOW, T_P, T_U0, T_U0TOP, T_UP, W_Q, W_R

# Cephes' atan (S. L. Moshier, atan.c): a rational approximation in x^2 on |x| <= 0.66, with
# 0.66 < x <= 1 reduced by atan(x) = pi/4 + atan((x - 1) / (x + 1)); relative error ~2e-16
_AP = (-8.750608600031904122785e-1, -1.615753718733365076637e1, -7.500855792314704667340e1,
       -1.228866684490136173410e2, -6.485021904942025371773e1)
_AQ = (2.485846490142306297962e1, 1.650270098316988542046e2, 4.328810604912902668951e2,
       4.853903996359136964868e2, 1.945506571482613964425e2)
_MOREBITS = 6.123233995736765886130e-17    # pi/2 - float(pi/2)


@njit(cache=True, fastmath=FASTMATH, inline='always')
def angle(sn: float, cs: float) -> float:
    """``atan2(sn, cs)`` for ``sn >= 0`` (an angle in [0, pi]), inlined: within 2 ulp of libm's.

    The joint energy takes the angle of each link end to its rest direction from the norm of a
    cross product and a dot product, 12 per module per evaluation; libm's ``atan2`` is a call
    that took ~18 ns against ~6 ns inlined here (``test/unit/test_model_angle.py`` checks the
    accuracy, NaN and the limits). NaN in, NaN out; ``angle(0, 0)`` is 0, as ``atan2``.
    """
    ax = abs(cs)
    swap = sn > ax
    if swap:
        t = ax / sn
    elif ax > 0.0:
        t = sn / ax
    else:
        return sn + ax       # both zero: 0, as atan2(0, 0); a NaN stays NaN
    if t > 0.66:
        x = (t - 1.0) / (t + 1.0)
        base = 0.25 * math.pi
        more = 0.5 * _MOREBITS
    else:
        x = t
        base = 0.0
        more = 0.0
    z = x * x
    p = (((_AP[0] * z + _AP[1]) * z + _AP[2]) * z + _AP[3]) * z + _AP[4]
    q = ((((z + _AQ[0]) * z + _AQ[1]) * z + _AQ[2]) * z + _AQ[3]) * z + _AQ[4]
    r = base + (x + x * (z * p / q) + more)
    if swap:
        r = (0.5 * math.pi - r) + _MOREBITS
    if cs < 0.0:
        r = (math.pi - r) + 2.0 * _MOREBITS
    return r


@njit(cache=True, fastmath=FASTMATH, inline='always')
def theta_over_sin(sn: float, th: float) -> float:
    """``theta / sin(theta)`` from ``sin(theta)`` and ``theta`` (series near 0)."""
    if th < 1e-4:
        t2 = th * th
        return 1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0
    return th / sn


@njit(cache=True, fastmath=FASTMATH, inline='always')
def h_theta(sn: float, cs: float, th: float) -> float:
    """``(d/dtheta (theta / sin theta)) / theta`` (series near 0)."""
    if th < 1e-2:
        t2 = th * th
        return 1.0 / 3.0 + 7.0 * t2 / 90.0 + 31.0 * t2 * t2 / 2520.0
    return (sn - th * cs) / (th * sn * sn)


@njit(cache=True, fastmath=FASTMATH, inline='always')
def link_geometry(W: np.ndarray, tabs: np.ndarray, c: int,
                  m: int) -> tuple[int, float, float, float, float, float, float, float,
                                   float, float, float]:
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


@njit(cache=True, fastmath=FASTMATH, inline='always')
def cross_dot(u0: float, u1: float, u2: float, v0: float, v1: float,
              v2: float) -> tuple[float, float, float, float, float]:
    """``(u x v, |u x v|, u . v)`` flattened: sine and cosine of the angle of unit vectors."""
    x = u1 * v2 - u2 * v1
    y = u2 * v0 - u0 * v2
    z = u0 * v1 - u1 * v0
    return x, y, z, math.sqrt(x * x + y * y + z * z), u0 * v0 + u1 * v1 + u2 * v2

