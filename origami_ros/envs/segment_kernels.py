"""The arm's collision segments of many arms, compiled and bit for bit ``arm_segments``.

:func:`arm_segments_exact` returns what :func:`origami_ros.envs.collision.arm_segments`
returns, every bit: the joint directions ``U = R @ [cos, sin, 0]`` come from the same numpy
matmul (a scalar sum of the three products rounds differently, by up to ~1e-16), every other
operation of ``arm_segments``' formulas is done in its order in one compiled pass instead of
~40 numpy calls. It is the one compiled builder: the training env's collision check
(:func:`origami_ros.envs.arm_kernels.arm_collisions`) and the planner's path clearance
(:func:`origami_ros.envs.clearance_kernels.arm_min_distance`) both build their segments with
it, so both see the reference's segments. ``arm_segments`` (numpy) stays the reference and the
API for one-off checks.

Pure numpy/numba, no rclpy. ``test/unit/test_segment_kernels.py`` and
``test/unit/test_arm_kernels.py`` compare the segments with ``arm_segments`` exactly.
"""
from __future__ import annotations

import numpy as np
from numba import njit

# arm_segments' own joint-direction array: the matmul below is its matmul on the same numbers
from .collision import UNIT_JOINT_DIRECTIONS, ArmGeometry, plate_pose_array

__all__ = ['arm_segments_exact']


@njit(cache=True, nogil=True)
def _segments_exact(T: np.ndarray, U: np.ndarray, r: float, plate: float,  # pragma: no cover
                    prot: float, margin: float, p0: np.ndarray, p1: np.ndarray) -> None:
    """``arm_segments``' segments of arms T (B, N+1, 4, 4) into p0, p1 (B, M, 3).

    ``U`` (B, N+1, 3 xyz, 3 k): numpy's ``R @ UNIT_JOINT_DIRECTIONS`` (a matmul whose
    rounding a scalar loop need not repeat); the rest are ``arm_segments``' elementwise
    operations in its order:
    ``P = o + (plate + prot) ez + r u``, ``Q = o - prot ez + r u``, outline
    ``o + (plate / 2) ez + (r + margin) u``.
    """
    B = T.shape[0]
    n = T.shape[1] - 1
    cp = plate + prot
    half = 0.5 * plate
    rm = r + margin
    base = 6 * n
    for b in range(B):
        for j in range(n):
            ccw = j % 2 == 0
            for k in range(3):
                kn = (k + 1) % 3
                for x in range(3):
                    P = T[b, j, x, 3] + cp * T[b, j, x, 2] + r * U[b, j, x, k]
                    Q = T[b, j + 1, x, 3] - prot * T[b, j + 1, x, 2] + r * U[b, j + 1, x, k]
                    p0[b, 6 * j + k, x] = P
                    p1[b, 6 * j + k, x] = Q
                    if ccw:   # odd module (1-based): P_{k+1} - Q_k
                        p0[b, 6 * j + 3 + k, x] = (T[b, j, x, 3] + cp * T[b, j, x, 2]
                                                   + r * U[b, j, x, kn])
                        p1[b, 6 * j + 3 + k, x] = Q
                    else:     # even: P_k - Q_{k+1}
                        p0[b, 6 * j + 3 + k, x] = P
                        p1[b, 6 * j + 3 + k, x] = (T[b, j + 1, x, 3]
                                                   - prot * T[b, j + 1, x, 2]
                                                   + r * U[b, j + 1, x, kn])
        for j in range(n + 1):
            for k in range(3):
                kn = (k + 1) % 3
                for x in range(3):
                    mid = T[b, j, x, 3] + half * T[b, j, x, 2]
                    p0[b, base + 3 * j + k, x] = mid + rm * U[b, j, x, k]
                    p1[b, base + 3 * j + k, x] = mid + rm * U[b, j, x, kn]


def arm_segments_exact(plate_poses: np.ndarray, geometry: ArmGeometry | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~origami_ros.envs.collision.arm_segments` (the same bits), mostly compiled.

    Args:
        plate_poses: (..., N+1, 4, 4) world transforms of every plate's bottom-face centre,
            base plate first (as ``Equilibrium.plate_poses``), N >= 1.
        geometry: defaults to the spec's values.

    Returns:
        ``(p0, p1)``, each (..., M, 3) with M = 6 N + 3 (N + 1), C-contiguous, in
        ``arm_segments``' order.
    """
    g = geometry or ArmGeometry()
    T = plate_pose_array(plate_poses)   # collision.arm_segments' shape check
    lead = T.shape[:-3]
    T = np.ascontiguousarray(T.reshape((-1,) + T.shape[-3:]))
    n = T.shape[1] - 1
    M = 6 * n + 3 * (n + 1)
    U = np.ascontiguousarray(T[..., :3, :3] @ UNIT_JOINT_DIRECTIONS)   # arm_segments' matmul
    p0 = np.empty((T.shape[0], M, 3))
    p1 = np.empty((T.shape[0], M, 3))
    _segments_exact(T, U, float(g.r), float(g.plate_thickness), float(g.protrusion),
                    float(g.outline_margin), p0, p1)
    return p0.reshape(lead + (M, 3)), p1.reshape(lead + (M, 3))
