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

