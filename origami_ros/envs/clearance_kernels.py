"""Smallest arm-obstacle distance of many arm poses in one numba call (the planner's paths).

:func:`arm_min_distance` gives, bit for bit, what
:func:`origami_ros.envs.collision.min_distance` gives for a batch of plate poses: the same
segments as :func:`~origami_ros.envs.collision.arm_segments` (bit for bit: the compiled builder
:func:`~origami_ros.envs.segment_kernels.arm_segments_exact`, which the training env's
collision check shares), the same
upper bound (the nearest segment end point), the same bounding-box prefilter (a segment is
checked exactly only when its box's distance to an obstacle's bounds is at most
``ub (1 + 1e-12) + 1e-12``) and the same exact distance (the kernel of
:func:`~origami_ros.envs.boxes.segment_box_distance`), in one compiled pass per arm instead
of ~30 numpy calls over (arms, segments, obstacles) arrays. The planner's
:func:`~origami_ros.design.tendon_paths.simulate_paths` checks every row of every path with
it (issue 25: the collision check was ~25 % of a fragile goal's design search).

Pure numpy/numba, no rclpy. ``test/unit/test_clearance_kernels.py`` compares it with
``min_distance``.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .boxes import box_arrays, box_world_bounds, segment_bounds_gap, segment_box_one
from .collision import ArmGeometry
from .segment_kernels import arm_segments_exact

__all__ = ['arm_min_distance']


@njit(cache=True, nogil=True)
def _point_box(px: float, py: float, pz: float, b: np.ndarray,
               k: int) -> float:  # pragma: no cover - compiled
    """``point_box_distance`` of one point and box row ``b[k]`` (the same operations)."""
    ax = px - b[k, 0]
    ay = py - b[k, 1]
    c, s = b[k, 3], b[k, 4]
    qx = c * ax + s * ay
    qy = c * ay - s * ax
    qz = pz - b[k, 2]
    dx = qx - min(max(qx, b[k, 5]), b[k, 6])
    dy = qy - min(max(qy, b[k, 7]), b[k, 8])
    dz = qz - min(max(qz, b[k, 9]), b[k, 10])
    return np.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, nogil=True)
def _min_distance(p0: np.ndarray, p1: np.ndarray, boxes: np.ndarray, blo: np.ndarray,
                  bhi: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    """out[a]: smallest distance of arm a's segments p0, p1 (A, M, 3) to the boxes."""
    A, M = p0.shape[0], p0.shape[1]
    K = boxes.shape[0]
    q0 = np.empty((1, 3))
    q1 = np.empty((1, 3))
    bb = np.empty((1, boxes.shape[1]))
    d = np.empty(1)
    for a in range(A):
        bad = False
        ub = np.inf
        for m in range(M):
            for i in range(3):
                if not (np.isfinite(p0[a, m, i]) and np.isfinite(p1[a, m, i])):
                    bad = True
            for k in range(K):
                d0 = _point_box(p0[a, m, 0], p0[a, m, 1], p0[a, m, 2], boxes, k)
                d1 = _point_box(p1[a, m, 0], p1[a, m, 1], p1[a, m, 2], boxes, k)
                ub = min(ub, min(d0, d1))
        if bad:                          # numpy's answer for a non-finite pose
            out[a] = np.nan
            continue
        thr = ub * (1 + 1e-12) + 1e-12
        best = ub
        for m in range(M):
            for k in range(K):
                if not segment_bounds_gap(p0, p1, a, m, blo, bhi, k) <= thr:
                    continue
                best = min(best, segment_box_one(p0, p1, a, m, boxes, k, q0, q1, bb, d))
        out[a] = best


def arm_min_distance(plate_poses: np.ndarray, obstacles: object,
                     geometry: ArmGeometry | None = None) -> np.ndarray:
    """``collision.min_distance(plate_poses, obstacles, geometry)``, compiled: (...) mm.

    ``obstacles``: anything :func:`~origami_ros.envs.boxes.box_arrays` takes; ``inf``
    without obstacles, NaN for a pose that is not finite.
    """
    rows = np.ascontiguousarray(box_arrays(obstacles), dtype=np.float64)
    p0, p1 = arm_segments_exact(plate_poses, geometry)
    lead = p0.shape[:-2]
    if rows.shape[0] == 0:
        return np.full(lead, np.inf)
    lo, hi = box_world_bounds(rows)
    p0 = np.ascontiguousarray(p0.reshape((-1,) + p0.shape[-2:]))
    p1 = np.ascontiguousarray(p1.reshape((-1,) + p1.shape[-2:]))
    out = np.empty(p0.shape[0])
    _min_distance(p0, p1, rows, np.ascontiguousarray(lo, dtype=np.float64),
                  np.ascontiguousarray(hi, dtype=np.float64), out)
    return out.reshape(lead)
