"""Batched collision of many arms in one numba call (the training env's per-step check).

:func:`arm_collisions` gives, for a batch of arms and several clearances at once, exactly the
answer of :func:`origami_ros.envs.collision.in_collision` called once per clearance: the same
segments (:func:`~origami_ros.envs.collision.arm_segments`, same order and formulas), the same
bounding-box prefilter (a pair is checked exactly only when its boxes' distance is below
``c (1 + 1e-12) + 1e-12``) and the same exact distance (the kernel of
:func:`~origami_ros.envs.boxes.segment_box_distance`), with the segments built in one compiled
pass instead of ~40 numpy calls and each arm's segments reused for every clearance.
:func:`arm_segments_batch` is the segment builder alone (checked against ``arm_segments``).

Pure numpy/numba, no rclpy. The numpy functions in :mod:`~origami_ros.envs.collision` stay
the reference (and the API for one-off checks); ``test/unit/test_arm_kernels.py`` compares.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .boxes import box_arrays, box_world_bounds, segment_bounds_gap, segment_box_one
from .collision import ArmGeometry

__all__ = ['arm_collisions', 'arm_segments_batch', 'BoxSet']

_COS = np.cos(2.0 * np.pi * np.arange(3) / 3.0)
_SIN = np.sin(2.0 * np.pi * np.arange(3) / 3.0)


@njit(cache=True, nogil=True)
def _segments(T: np.ndarray, cs: np.ndarray, sn: np.ndarray,  # pragma: no cover
              r: float, plate: float, prot: float, margin: float,
              p0: np.ndarray, p1: np.ndarray) -> None:
    """Segments of arms T (B, N+1, 4, 4) into p0, p1 (B, M, 3), ``arm_segments``' order."""
    B = T.shape[0]
    n = T.shape[1] - 1
    U = np.empty((n + 1, 3, 3))
    for b in range(B):
        for j in range(n + 1):
            for k in range(3):
                for x in range(3):
                    # (R @ [cos, sin, 0])_x
                    U[j, k, x] = (T[b, j, x, 0] * cs[k] + T[b, j, x, 1] * sn[k]
                                  + T[b, j, x, 2] * 0.0)
        for j in range(n):
            ccw = j % 2 == 0
            for k in range(3):
                kn = (k + 1) % 3
                for x in range(3):
                    P = T[b, j, x, 3] + (plate + prot) * T[b, j, x, 2] + r * U[j, k, x]
                    Q = T[b, j + 1, x, 3] - prot * T[b, j + 1, x, 2] + r * U[j + 1, k, x]
                    p0[b, 6 * j + k, x] = P
                    p1[b, 6 * j + k, x] = Q
                    if ccw:   # odd module (1-based): P_{k+1} - Q_k
                        Pn = T[b, j, x, 3] + (plate + prot) * T[b, j, x, 2] + r * U[j, kn, x]
                        p0[b, 6 * j + 3 + k, x] = Pn
                        p1[b, 6 * j + 3 + k, x] = Q
                    else:     # even: P_k - Q_{k+1}
                        Qn = T[b, j + 1, x, 3] - prot * T[b, j + 1, x, 2] + r * U[j + 1, kn, x]
                        p0[b, 6 * j + 3 + k, x] = P
                        p1[b, 6 * j + 3 + k, x] = Qn
        base = 6 * n
        for j in range(n + 1):
            for k in range(3):
                kn = (k + 1) % 3
                for x in range(3):
                    mid = T[b, j, x, 3] + (0.5 * plate) * T[b, j, x, 2]
                    p0[b, base + 3 * j + k, x] = mid + (r + margin) * U[j, k, x]
                    p1[b, base + 3 * j + k, x] = mid + (r + margin) * U[j, kn, x]


@njit(cache=True, nogil=True)
def _collisions(p0: np.ndarray, p1: np.ndarray, boxes: np.ndarray,  # pragma: no cover
                blo: np.ndarray, bhi: np.ndarray, clear: np.ndarray, hit: np.ndarray) -> None:
    """Set hit[b, c] when some segment of arm b strictly closer than clear[c] to a box.

    Prefilter and exact check as ``in_collision`` (per clearance: pairs whose bounding boxes
    are within ``c (1 + 1e-12) + 1e-12``, then the exact distance ``< c``).
    """
    B, M = p0.shape[0], p0.shape[1]
    K = boxes.shape[0]
    C = clear.shape[0]
    thr = np.empty(C)
    tmax = -np.inf
    for c in range(C):
        thr[c] = clear[c] * (1 + 1e-12) + 1e-12
        tmax = max(tmax, thr[c])
    q0 = np.empty((1, 3))
    q1 = np.empty((1, 3))
    bb = np.empty((1, boxes.shape[1]))
    d = np.empty(1)
    for b in range(B):
        for m in range(M):
            for k in range(K):
                lb = segment_bounds_gap(p0, p1, b, m, blo, bhi, k)
                if not lb < tmax:
                    continue
                need = False
                for c in range(C):
                    if lb < thr[c] and not hit[b, c]:
                        need = True
                if not need:
                    continue
                dist = segment_box_one(p0, p1, b, m, boxes, k, q0, q1, bb, d)
                for c in range(C):
                    if lb < thr[c] and dist < clear[c]:
                        hit[b, c] = True


class BoxSet:
    """Obstacles prepared once for :func:`arm_collisions`: box rows and world bounds."""

    def __init__(self, obstacles: object) -> None:
        self.rows = np.ascontiguousarray(box_arrays(obstacles), dtype=np.float64)
        lo, hi = box_world_bounds(self.rows) if len(self.rows) else (np.zeros((0, 3)),) * 2
        self.lo = np.ascontiguousarray(lo, dtype=np.float64)
        self.hi = np.ascontiguousarray(hi, dtype=np.float64)

    def __len__(self) -> int:
        return self.rows.shape[0]


def _poses(plate_poses: np.ndarray) -> tuple[np.ndarray, tuple]:
    T = np.asarray(plate_poses, dtype=np.float64)
    if T.ndim < 3 or T.shape[-2:] != (4, 4) or T.shape[-3] < 2:
        raise ValueError('plate_poses: expected shape (..., N+1, 4, 4) with N >= 1, '
                         f'got {T.shape}')
    lead = T.shape[:-3]
    return np.ascontiguousarray(T.reshape((-1,) + T.shape[-3:])), lead


def arm_segments_batch(plate_poses: np.ndarray, geometry: ArmGeometry | None = None,
                       ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`~origami_ros.envs.collision.arm_segments` compiled: p0, p1 (..., M, 3)."""
    g = geometry or ArmGeometry()
    T, lead = _poses(plate_poses)
    n = T.shape[1] - 1
    M = 6 * n + 3 * (n + 1)
    p0 = np.empty((T.shape[0], M, 3))
    p1 = np.empty((T.shape[0], M, 3))
    _segments(T, _COS, _SIN, float(g.r), float(g.plate_thickness), float(g.protrusion),
              float(g.outline_margin), p0, p1)
    return p0.reshape(lead + (M, 3)), p1.reshape(lead + (M, 3))


def arm_collisions(plate_poses: np.ndarray, obstacles: object, clearances: object,
                   geometry: ArmGeometry | None = None) -> np.ndarray:
    """Collision at each of several clearances: bool (..., C).

    ``[..., c]`` is ``in_collision(plate_poses, obstacles, clearance=clearances[c],
    geometry=geometry)``. ``obstacles``: a :class:`BoxSet` (prepared once) or anything
    :func:`~origami_ros.envs.boxes.box_arrays` takes.
    """
    box = obstacles if isinstance(obstacles, BoxSet) else BoxSet(obstacles)
    clear = np.atleast_1d(np.asarray(clearances, dtype=np.float64))
    if clear.ndim != 1 or not np.all(np.isfinite(clear)):
        raise ValueError(f'clearances: expected finite numbers, got {clearances!r}')
    p0, p1 = arm_segments_batch(plate_poses, geometry)
    lead = p0.shape[:-2]
    p0 = p0.reshape((-1,) + p0.shape[-2:])
    p1 = p1.reshape((-1,) + p1.shape[-2:])
    hit = np.zeros((p0.shape[0], clear.shape[0]), dtype=np.bool_)
    if len(box):
        _collisions(p0, p1, box.rows, box.lo, box.hi, clear, hit)
    return hit.reshape(lead + (clear.shape[0],))
