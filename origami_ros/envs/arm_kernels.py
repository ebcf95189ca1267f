"""Batched collision of many arms in one numba call (the training env's per-step check).

:func:`arm_collisions` gives, for a batch of arms and several clearances at once, exactly the
answer of :func:`origami_ros.envs.collision.in_collision` called once per clearance: the same
segments, bit for bit (:func:`~origami_ros.envs.segment_kernels.arm_segments_exact`, the
compiled builder of :func:`~origami_ros.envs.collision.arm_segments`' segments that the
planner's clearance shares), the same bounding-box prefilter (a pair is checked exactly only
when its boxes' distance is below ``c (1 + 1e-12) + 1e-12``) and the same exact distance (the
kernel of :func:`~origami_ros.envs.boxes.segment_box_distance`), in one compiled pass
instead of ~40 numpy calls, each arm's segments reused for every clearance.

Pure numpy/numba, no rclpy. The numpy functions in :mod:`~origami_ros.envs.collision` stay
the reference (and the API for one-off checks); ``test/unit/test_arm_kernels.py`` compares.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .boxes import box_arrays, box_world_bounds, segment_bounds_gap, segment_box_one
from .collision import ArmGeometry
from .segment_kernels import arm_segments_exact

__all__ = ['arm_collisions', 'BoxSet']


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
    p0, p1 = arm_segments_exact(plate_poses, geometry)
    lead = p0.shape[:-2]
    p0 = p0.reshape((-1,) + p0.shape[-2:])
    p1 = p1.reshape((-1,) + p1.shape[-2:])
    hit = np.zeros((p0.shape[0], clear.shape[0]), dtype=np.bool_)
    if len(box):
        _collisions(p0, p1, box.rows, box.lo, box.hi, clear, hit)
    return hit.reshape(lead + (clear.shape[0],))
