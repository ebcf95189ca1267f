"""Box obstacles (scenes) and the exact distances of points and segments to them.

Reference: ``docs/spec/tasks.md``, "Any scene" (a scene of boxes is read by
:mod:`origami_ros.envs.scene`). A rectangle (:mod:`origami_ros.envs.rectangles`) is a box 0
thick in x and gives the same answer. Pure numpy and one numba kernel, vectorised over any
leading batch shape. The arm-level checks are in :mod:`origami_ros.envs.collision`.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from origami_ros.envs.rectangles import Rectangle

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ['BOX_COLS', 'Box', 'box_arrays', 'box_poses', 'box_world_bounds',
           'point_box_distance', 'segment_box_distance', 'segment_box_distance_numpy',
           'segment_bounds_gap', 'segment_box_one']

# Columns of a box array row: the pivot (3) the box turns about, cos and sin of its turn about
# the world z axis, then its bounds in its own frame: x_lo, x_hi, y_lo, y_hi, z_lo, z_hi, where
# a world point p has the local coordinates  Rz(-yaw) (p - pivot).  An unturned box has the
# pivot at the origin and its world bounds as local bounds (exactly, no round-off), a turned one
# its centre as pivot and +-half its edge lengths as bounds.
BOX_COLS = 11


@dataclass(frozen=True)
class Box:
    """A box obstacle: centre, edge lengths (mm) and a turn about the world z axis (degrees).

    The edge lengths are full lengths along the box's own x, y, z. A task's wall is a box 0
    thick in x.

    Attributes:
        center: (3,) centre in the world (``base_link``) frame, mm.
        size: (3,) full edge lengths >= 0, mm.
        yaw_deg: turn about the world z axis, degrees (counter-clockwise seen from above).
    """

    center: tuple
    size: tuple
    yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        c = tuple(float(v) for v in np.asarray(self.center, dtype=float).reshape(-1))
        s = tuple(float(v) for v in np.asarray(self.size, dtype=float).reshape(-1))
        if len(c) != 3 or len(s) != 3:
            raise ValueError(f'Box: center and size need 3 numbers each, got {self.center!r} '
                             f'and {self.size!r}')
        if not all(np.isfinite(v) for v in c + s + (float(self.yaw_deg),)):
            raise ValueError(f'Box: center, size and yaw_deg must be finite, got {c}, {s}, '
                             f'{self.yaw_deg!r}')
        if min(s) < 0.0:
            raise ValueError(f'Box: size must be >= 0 along every axis, got {s}')
        object.__setattr__(self, 'center', c)
        object.__setattr__(self, 'size', s)
        object.__setattr__(self, 'yaw_deg', float(self.yaw_deg))

    @classmethod
    def from_rectangle(cls, rect: Rectangle) -> Box:
        """The same obstacle as a box 0 thick in x (gives the same collisions)."""
        return cls(center=(rect.x0, 0.5 * (rect.y_lo + rect.y_hi), 0.5 * (rect.z_lo + rect.z_hi)),
                   size=(0.0, rect.y_hi - rect.y_lo, rect.z_hi - rect.z_lo))

    def as_array(self) -> np.ndarray:
        """The box as one row of :data:`BOX_COLS` numbers (see the comment at ``BOX_COLS``)."""
        c = np.asarray(self.center)
        h = 0.5 * np.asarray(self.size)
        if self.yaw_deg % 360.0 == 0.0:
            lo, hi = c - h, c + h
            return np.array([0.0, 0.0, 0.0, 1.0, 0.0, lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]])
        a = np.deg2rad(self.yaw_deg)
        return np.array([c[0], c[1], c[2], np.cos(a), np.sin(a),
                         -h[0], h[0], -h[1], h[1], -h[2], h[2]])

    def corners(self) -> np.ndarray:
        """(8, 3) world corners, mm.

        Corner ``4 i + 2 j + k`` is at the low / high bound of the box's own x, y, z for
        i, j, k = 0 / 1.
        """
        return _box_corners(self.as_array()[None])[0]

    def faces(self) -> np.ndarray:
        """(6, 4, 3) world corners of the six faces, each in order around it, mm (drawing)."""
        return self.corners()[_FACES]


_FACES = np.array([[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4],
                   [1, 3, 7, 5]])


def _rect_to_box_row(r: ArrayLike) -> np.ndarray:
    """A rectangle row ``[x0, y_lo, y_hi, z_lo, z_hi]`` as an unturned box row (exact)."""
    x0, yl, yh, zl, zh = (float(v) for v in r)
    return np.array([0.0, 0.0, 0.0, 1.0, 0.0, x0, x0, yl, yh, zl, zh])


def box_arrays(obstacles: Any) -> np.ndarray:
    """Obstacles as a (K, :data:`BOX_COLS`) float array of box rows.

    Accepts None, a :class:`Box` or :class:`Rectangle`, anything with a ``boxes`` attribute (a
    scene), a sequence of boxes / rectangles / rectangle mappings / 5-sequences, or an array of
    shape (5,), (K, 5) (rectangles) or (K, BOX_COLS) (box rows).

    Raises:
        ValueError: anything else, naming what was given.
    """
    if obstacles is None:
        return np.zeros((0, BOX_COLS))
    if hasattr(obstacles, 'boxes'):
        obstacles = obstacles.boxes
    if isinstance(obstacles, (Box, Rectangle)):
        obstacles = [obstacles]
    if isinstance(obstacles, np.ndarray):
        arr = np.asarray(obstacles, dtype=float)
        if arr.ndim == 1:
            arr = arr[None]
        if arr.ndim == 2 and arr.shape[1] == BOX_COLS:
            return arr
        if arr.ndim == 2 and arr.shape[1] == 5:
            return np.array([_rect_to_box_row(r) for r in arr]).reshape(-1, BOX_COLS)
        raise ValueError(f'obstacles: expected shape (K, 5) or (K, {BOX_COLS}), got {arr.shape}')
    rows = []
    for o in obstacles:
        if isinstance(o, Box):
            rows.append(o.as_array())
        elif isinstance(o, Rectangle):
            rows.append(_rect_to_box_row(o.as_array()))
        elif isinstance(o, Mapping):
            rows.append(_rect_to_box_row(Rectangle.from_mapping(o).as_array()))
        else:
            a = np.asarray(o, dtype=float).reshape(-1)
            if a.shape == (5,):
                rows.append(_rect_to_box_row(a))
            elif a.shape == (BOX_COLS,):
                rows.append(a)
            else:
                raise ValueError(f'obstacles: an entry must be a Box, a Rectangle, a mapping or '
                                 f'5 / {BOX_COLS} numbers, got {o!r}')
    return np.array(rows, dtype=float).reshape(-1, BOX_COLS) if rows else np.zeros((0, BOX_COLS))


def _box_corners(boxes: np.ndarray) -> np.ndarray:
    """(K, 8, 3) world corners of box rows."""
    b = np.asarray(boxes, dtype=float)
    lx = np.stack(np.meshgrid([0, 1], [0, 1], [0, 1], indexing='ij'), -1).reshape(8, 3)
    lo = b[:, [5, 7, 9]]
    hi = b[:, [6, 8, 10]]
    q = lo[:, None, :] + lx[None] * (hi - lo)[:, None, :]           # (K, 8, 3) local
    c, s = b[:, 3, None], b[:, 4, None]
    x = c * q[..., 0] - s * q[..., 1] + b[:, 0, None]
    y = s * q[..., 0] + c * q[..., 1] + b[:, 1, None]
    z = q[..., 2] + b[:, 2, None]
    return np.stack([x, y, z], axis=-1)


def box_poses(boxes: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (K, 3) mm, full sizes (K, 3) mm and turns about z (K,) rad of boxes (drawing)."""
    b = box_arrays(boxes)
    lo, hi = b[:, [5, 7, 9]], b[:, [6, 8, 10]]
    cl = 0.5 * (lo + hi)
    c, s = b[:, 3], b[:, 4]
    centre = np.stack([b[:, 0] + c * cl[:, 0] - s * cl[:, 1],
                       b[:, 1] + s * cl[:, 0] + c * cl[:, 1], b[:, 2] + cl[:, 2]], axis=1)
    return centre, hi - lo, np.arctan2(s, c)


def box_world_bounds(boxes: Any) -> tuple[np.ndarray, np.ndarray]:
    """World axis-aligned bounds ``(lo, hi)`` (K, 3) of boxes (exact for unturned ones)."""
    b = box_arrays(boxes)
    lo, hi = b[:, [5, 7, 9]], b[:, [6, 8, 10]]
    turned = (b[:, 3] != 1.0) | (b[:, 4] != 0.0) | np.any(b[:, :3] != 0.0, axis=1)
    if not turned.any():
        return lo, hi
    cl, hl = 0.5 * (lo + hi), 0.5 * (hi - lo)
    c, s = b[:, 3], b[:, 4]
    wc = np.stack([b[:, 0] + c * cl[:, 0] - s * cl[:, 1], b[:, 1] + s * cl[:, 0] + c * cl[:, 1],
                   b[:, 2] + cl[:, 2]], axis=1)
    wh = np.stack([np.abs(c) * hl[:, 0] + np.abs(s) * hl[:, 1],
                   np.abs(s) * hl[:, 0] + np.abs(c) * hl[:, 1], hl[:, 2]], axis=1)
    pad = 1e-9 * (1.0 + np.abs(wc) + wh)         # round-off of the turn: bounds stay outside
    lo = np.where(turned[:, None], wc - wh - pad, lo)
    hi = np.where(turned[:, None], wc + wh + pad, hi)
    return lo, hi


def _to_local(p: np.ndarray, b: np.ndarray):
    """World points p (..., 3) in the frames of box rows b (..., 11): three arrays (...)."""
    px = p[..., 0] - b[..., 0]
    py = p[..., 1] - b[..., 1]
    c, s = b[..., 3], b[..., 4]
    return c * px + s * py, c * py - s * px, p[..., 2] - b[..., 2]


def point_box_distance(p: ArrayLike, boxes: Any) -> np.ndarray:
    """Distance of points ``p`` (..., 3) to boxes (box rows broadcast against ``...``) -> (...).

    Zero inside a box.
    """
    b = box_arrays(boxes) if not isinstance(boxes, np.ndarray) else np.asarray(boxes, float)
    if b.shape[-1] == 5:
        b = box_arrays(b)
    p = np.asarray(p, dtype=float)
    qx, qy, qz = _to_local(p, b)
    dx = qx - np.clip(qx, b[..., 5], b[..., 6])
    dy = qy - np.clip(qy, b[..., 7], b[..., 8])
    dz = qz - np.clip(qz, b[..., 9], b[..., 10])
    return np.sqrt(dx * dx + dy * dy + dz * dz)


def _segments_and_boxes(p0: ArrayLike, p1: ArrayLike, boxes: Any) -> tuple[np.ndarray, np.ndarray,
                        np.ndarray]:
    """The segments' end points (..., 3) and the boxes as box rows, checked."""
    b = np.asarray(boxes, dtype=float)
    if b.shape[-1] != BOX_COLS:
        b = box_arrays(boxes)
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    if p0.shape[-1] != 3 or p1.shape[-1] != 3:
        raise ValueError(f'p0, p1: expected shape (..., 3), got {p0.shape} and {p1.shape}')
    return p0, p1, b


def segment_box_distance_numpy(p0: ArrayLike, p1: ArrayLike, boxes: Any) -> np.ndarray:
    """:func:`segment_box_distance` vectorised in numpy (same method; kept as a cross-check)."""
    p0, p1, b = _segments_and_boxes(p0, p1, boxes)
    q0 = _to_local(p0, b)
    q1 = _to_local(p1, b)
    shape = np.broadcast_shapes(q0[0].shape, q1[0].shape)
    e = [np.broadcast_to(v, shape)[..., None] for v in q0]
    u = [np.broadcast_to(w - v, shape)[..., None] for v, w in zip(q0, q1)]
    lo = [np.broadcast_to(b[..., 5 + 2 * i], shape)[..., None] for i in range(3)]
    hi = [np.broadcast_to(b[..., 6 + 2 * i], shape)[..., None] for i in range(3)]
    parts = [np.zeros(shape + (1,)), np.ones(shape + (1,))]
    with np.errstate(divide='ignore', invalid='ignore'):
        for i in range(3):
            nz = u[i] != 0.0
            r = 1.0 / np.where(nz, u[i], 1.0)
            parts.append(np.where(nz, (lo[i] - e[i]) * r, 0.0))
            parts.append(np.where(nz, (hi[i] - e[i]) * r, 0.0))
    brk = np.sort(np.clip(np.concatenate(parts, axis=-1), 0.0, 1.0), axis=-1)   # (..., 8)
    a, bb = brk[..., :-1], brk[..., 1:]                                          # 7 pieces
    mid = 0.5 * (a + bb)
    A = 0.0
    Bc = 0.0
    for i in range(3):
        m = e[i] + mid * u[i]
        off = np.where(m < lo[i], e[i] - lo[i], np.where(m > hi[i], e[i] - hi[i], 0.0))
        act = (m < lo[i]) | (m > hi[i])
        A = A + np.where(act, u[i] * u[i], 0.0)
        Bc = Bc + u[i] * off
    with np.errstate(divide='ignore', invalid='ignore'):
        vert = np.where(A > 0.0, -Bc / np.where(A > 0.0, A, 1.0), a)
    cand = np.concatenate([brk, np.clip(vert, a, bb)], axis=-1)                 # (..., 15)
    sq = 0.0
    for i in range(3):
        x = e[i] + cand * u[i]
        dx = x - np.clip(x, lo[i], hi[i])
        sq = sq + dx * dx
    dist = np.sqrt(sq.min(axis=-1))
    # strict crossing of a face plane inside that face: exactly 0
    touch = np.zeros(shape, dtype=bool)
    for i in range(3):
        for f in (lo[i][..., 0], hi[i][..., 0]):
            da = e[i][..., 0] - f
            db = da + u[i][..., 0]
            cross = (da * db) < 0.0
            with np.errstate(divide='ignore', invalid='ignore'):
                t = np.where(cross, da / np.where(cross, da - db, 1.0), 0.0)
            ok = cross
            for j in range(3):
                if j != i:
                    c = e[j][..., 0] + t * u[j][..., 0]
                    ok = ok & (c >= lo[j][..., 0]) & (c <= hi[j][..., 0])
            touch |= ok
    return np.where(touch, 0.0, dist)


@njit(cache=True, nogil=True)
def _seg_box_kernel(p0: np.ndarray, p1: np.ndarray, b: np.ndarray,
                    out: np.ndarray):  # pragma: no cover - compiled
    """Exact segment-box distances of n pairs: p0, p1 (n, 3), b (n, BOX_COLS) -> out (n,).

    The method of :func:`segment_box_distance`, one pair at a time.
    """
    brk = np.empty(8)
    e = np.empty(3)
    u = np.empty(3)
    lo = np.empty(3)
    hi = np.empty(3)
    for n in range(p0.shape[0]):
        c, s = b[n, 3], b[n, 4]
        ax = p0[n, 0] - b[n, 0]
        ay = p0[n, 1] - b[n, 1]
        bx = p1[n, 0] - b[n, 0]
        by = p1[n, 1] - b[n, 1]
        e[0] = c * ax + s * ay
        e[1] = c * ay - s * ax
        e[2] = p0[n, 2] - b[n, 2]
        u[0] = (c * bx + s * by) - e[0]
        u[1] = (c * by - s * bx) - e[1]
        u[2] = (p1[n, 2] - b[n, 2]) - e[2]
        for i in range(3):
            lo[i] = b[n, 5 + 2 * i]
            hi[i] = b[n, 6 + 2 * i]
        # strict crossing of a face plane inside that face: 0
        touch = False
        for i in range(3):
            for f in (lo[i], hi[i]):
                da = e[i] - f
                db = da + u[i]
                if da * db < 0.0:
                    t = da / (da - db)
                    ok = True
                    for j in range(3):
                        if j != i:
                            cj = e[j] + t * u[j]
                            if cj < lo[j] or cj > hi[j]:
                                ok = False
                    if ok:
                        touch = True
        if touch:
            out[n] = 0.0
            continue
        brk[0] = 0.0
        brk[1] = 1.0
        for i in range(3):
            if u[i] != 0.0:
                r = 1.0 / u[i]
                brk[2 + 2 * i] = min(max((lo[i] - e[i]) * r, 0.0), 1.0)
                brk[3 + 2 * i] = min(max((hi[i] - e[i]) * r, 0.0), 1.0)
            else:
                brk[2 + 2 * i] = 0.0
                brk[3 + 2 * i] = 0.0
        brk.sort()
        best = np.inf
        for k in range(15):
            if k < 8:
                sc = brk[k]
            else:
                a, bb = brk[k - 8], brk[k - 7]
                mid = 0.5 * (a + bb)
                A = 0.0
                Bc = 0.0
                for i in range(3):
                    m = e[i] + mid * u[i]
                    if m < lo[i]:
                        A += u[i] * u[i]
                        Bc += u[i] * (e[i] - lo[i])
                    elif m > hi[i]:
                        A += u[i] * u[i]
                        Bc += u[i] * (e[i] - hi[i])
                sc = -Bc / A if A > 0.0 else a
                sc = min(max(sc, a), bb)
            sq = 0.0
            for i in range(3):
                x = e[i] + sc * u[i]
                if x < lo[i]:
                    sq += (x - lo[i]) * (x - lo[i])
                elif x > hi[i]:
                    sq += (x - hi[i]) * (x - hi[i])
            if sq < best:
                best = sq
        out[n] = np.sqrt(best)


#: the compiled kernel itself, for other kernels: ``segment_box_pairs(p0, p1, b, out)`` with
#: contiguous float arrays (n, 3), (n, 3), (n, BOX_COLS) -> out (n,) (envs.arm_kernels)
segment_box_pairs = _seg_box_kernel


@njit(cache=True, nogil=True, inline='always')
def segment_bounds_gap(p0: np.ndarray, p1: np.ndarray, a: int, m: int, blo: np.ndarray,
                       bhi: np.ndarray, k: int) -> float:  # pragma: no cover - compiled
    """A lower bound of a segment's distance to a box, for kernels.

    The distance between the bounding box of segment ``p0[a, m]``-``p1[a, m]`` and box ``k``'s
    world bounds ``blo[k]``, ``bhi[k]``.
    """
    sq = 0.0
    for i in range(3):
        lo = min(p0[a, m, i], p1[a, m, i])
        hi = max(p0[a, m, i], p1[a, m, i])
        g = max(max(blo[k, i] - hi, lo - bhi[k, i]), 0.0)
        sq = sq + g * g
    return np.sqrt(sq)


@njit(cache=True, nogil=True, inline='always')
def segment_box_one(p0: np.ndarray, p1: np.ndarray, a: int, m: int, boxes: np.ndarray, k: int,
                    q0: np.ndarray, q1: np.ndarray, bb: np.ndarray,
                    d: np.ndarray) -> float:  # pragma: no cover - compiled
    """Exact distance of segment ``p0[a, m]``-``p1[a, m]`` to box row ``boxes[k]``, for kernels.

    Through :data:`segment_box_pairs`, with the caller's one-row work arrays ``q0``, ``q1``,
    ``bb`` and ``d``.
    """
    for i in range(3):
        q0[0, i] = p0[a, m, i]
        q1[0, i] = p1[a, m, i]
    for i in range(boxes.shape[1]):
        bb[0, i] = boxes[k, i]
    _seg_box_kernel(q0, q1, bb, d)
    return d[0]


def segment_box_distance(p0: ArrayLike, p1: ArrayLike, boxes: Any) -> np.ndarray:
    """Exact minimum distance between segments ``p0-p1`` (..., 3) and boxes -> (...).

    ``boxes``: box rows (..., :data:`BOX_COLS`) broadcast against the segments' leading shape
    (or anything :func:`box_arrays` takes: a (K,) trailing axis the caller adds). Zero for a
    segment that touches, pierces or lies inside a box; a box 0 thick is a filled rectangle and
    gives :func:`segment_rectangle_distance`'s answer (up to round-off).

    Method (as :func:`segment_rectangle_distance`, in the box's own frame; a numba kernel, one
    pair at a time): along the segment ``q(s) = q0 + s u``, ``s in [0, 1]``, the squared
    distance ``f(s) = sum_i dist(q_i(s), [lo_i, hi_i])^2`` is convex and a quadratic between
    the (at most 6) values of ``s`` where a coordinate crosses a bound; its minimum is at a
    breakpoint (8 with 0 and 1) or the clipped vertex of one of the 7 pieces, and ``f`` is
    evaluated exactly at all 15 candidates (each an actual point of the segment, so round-off
    can only raise the result). A strict crossing of a face plane inside the face returns
    exactly 0. :func:`segment_box_distance_numpy` is the same method vectorised in numpy.
    """
    p0, p1, b = _segments_and_boxes(p0, p1, boxes)
    shape = np.broadcast_shapes(p0.shape[:-1], p1.shape[:-1], b.shape[:-1])
    f0 = np.ascontiguousarray(np.broadcast_to(p0, shape + (3,))).reshape(-1, 3)
    f1 = np.ascontiguousarray(np.broadcast_to(p1, shape + (3,))).reshape(-1, 3)
    fb = np.ascontiguousarray(np.broadcast_to(b, shape + (BOX_COLS,))).reshape(-1, BOX_COLS)
    out = np.empty(f0.shape[0])
    _seg_box_kernel(f0, f1, fb, out)
    return out.reshape(shape)
