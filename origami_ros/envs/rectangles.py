"""Rectangular obstacles and the exact distances of points and segments to them.

Reference: ``docs/spec/model.md``, "Obstacles and collision". An obstacle is a filled rectangle
in a plane ``x = x0`` spanning ``y in [y_lo, y_hi]``, ``z in [z_lo, z_hi]``. Pure numpy,
vectorised over any leading batch shape. The arm-level checks are in
:mod:`origami_ros.envs.collision`; boxes in :mod:`origami_ros.envs.boxes`.

The segment-rectangle distance is exact. :func:`segment_rectangle_distance` minimises the
squared distance along the segment, a convex piecewise quadratic (see its docstring).
:func:`segment_rectangle_distance_by_edges` is a second, independent exact method kept for
cross-checks: both sets are convex; if the segment pierces the plane inside the rectangle the
distance is 0; otherwise a closest pair has either a segment end point (point-rectangle
distance: clamp in y and z, add the offset in x) or a point of the rectangle's border in it (if
both points were interior, the segment would be parallel to the plane there, and sliding along it
keeps the distance until an end point or the border is reached). So the distance is the minimum
of 2 point-rectangle and 4 segment-to-edge distances. Both cover segments lying in the plane,
parallel to it, and zero-length segments without special cases.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ['Rectangle', 'obstacle_arrays', 'point_rectangle_distance',
           'segment_segment_distance', 'segment_rectangle_distance',
           'segment_rectangle_distance_by_edges']


@dataclass(frozen=True)
class Rectangle:
    """Filled rectangle in the plane ``x = x0``: ``y in [y_lo, y_hi]``, ``z in [z_lo, z_hi]``."""

    x0: float
    y_lo: float
    y_hi: float
    z_lo: float
    z_hi: float

    def __post_init__(self) -> None:
        vals = (self.x0, self.y_lo, self.y_hi, self.z_lo, self.z_hi)
        if not all(np.isfinite(v) for v in vals):
            raise ValueError(f'Rectangle: all bounds must be finite, got {vals}')
        if self.y_lo > self.y_hi or self.z_lo > self.z_hi:
            raise ValueError(f'Rectangle: need y_lo <= y_hi and z_lo <= z_hi, got {vals}')

    @classmethod
    def from_mapping(cls, m: Mapping) -> Rectangle:
        """From ``{x0, y: [lo, hi], z: [lo, hi]}`` or ``{x0, y_lo, y_hi, z_lo, z_hi}``."""
        if 'y' in m:
            return cls(float(m['x0']), float(m['y'][0]), float(m['y'][1]),
                       float(m['z'][0]), float(m['z'][1]))
        return cls(float(m['x0']), float(m['y_lo']), float(m['y_hi']),
                   float(m['z_lo']), float(m['z_hi']))

    def as_array(self) -> np.ndarray:
        """``[x0, y_lo, y_hi, z_lo, z_hi]``."""
        return np.array([self.x0, self.y_lo, self.y_hi, self.z_lo, self.z_hi], dtype=float)

    def corners(self) -> np.ndarray:
        """(4, 3) corners in order around the border."""
        x0, yl, yh, zl, zh = self.as_array()
        return np.array([[x0, yl, zl], [x0, yh, zl], [x0, yh, zh], [x0, yl, zh]])


def obstacle_arrays(obstacles: Any) -> np.ndarray:
    """Obstacles as a (K, 5) float array ``[x0, y_lo, y_hi, z_lo, z_hi]``.

    Accepts a :class:`Rectangle`, a sequence of them (or of mappings / 5-sequences), or an
    array of shape (5,) or (K, 5).
    """
    if obstacles is None:
        return np.zeros((0, 5))
    if isinstance(obstacles, Rectangle):
        return obstacles.as_array()[None]
    if isinstance(obstacles, np.ndarray):
        arr = np.asarray(obstacles, dtype=float)
    else:
        rows = []
        for o in obstacles:
            if isinstance(o, Rectangle):
                rows.append(o.as_array())
            elif isinstance(o, Mapping):
                rows.append(Rectangle.from_mapping(o).as_array())
            else:
                rows.append(np.asarray(o, dtype=float))
        arr = np.array(rows, dtype=float).reshape(-1, 5) if rows else np.zeros((0, 5))
    if arr.ndim == 1:
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 5:
        raise ValueError(f'obstacles: expected shape (K, 5), got {arr.shape}')
    return arr


def _rect_params(rect: Rectangle | ArrayLike):
    """Broadcastable (x0, y_lo, y_hi, z_lo, z_hi) from a Rectangle or (..., 5) array."""
    if isinstance(rect, Rectangle):
        return tuple(float(v) for v in rect.as_array())
    arr = np.asarray(rect, dtype=float)
    if arr.shape[-1] != 5:
        raise ValueError(f'rect: expected a Rectangle or an array (..., 5), got {arr.shape}')
    return tuple(arr[..., i] for i in range(5))


# --------------------------------------------------------------------------------------------
# primitive distances
# --------------------------------------------------------------------------------------------

def point_rectangle_distance(p: np.ndarray, rect: Rectangle | ArrayLike) -> np.ndarray:
    """Distance of points ``p`` (..., 3) to a filled rectangle -> (...)."""
    x0, yl, yh, zl, zh = _rect_params(rect)
    p = np.asarray(p, dtype=float)
    dx = p[..., 0] - x0
    dy = p[..., 1] - np.clip(p[..., 1], yl, yh)
    dz = p[..., 2] - np.clip(p[..., 2], zl, zh)
    return np.sqrt(dx * dx + dy * dy + dz * dz)


def _point_segment_distance(x: np.ndarray, q0: np.ndarray, d: np.ndarray, dd: np.ndarray):
    """Distance of points x to segments q0 + t d, t in [0, 1]; dd = d.d (may be 0)."""
    w = x - q0
    with np.errstate(divide='ignore', invalid='ignore'):
        wd = np.einsum('...i,...i->...', w, d)
        t = np.where(dd > 0.0, wd / np.where(dd > 0.0, dd, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    diff = w - t[..., None] * d
    return np.sqrt(np.einsum('...i,...i->...', diff, diff))


def segment_segment_distance(p0: ArrayLike, p1: ArrayLike, q0: ArrayLike,
                             q1: ArrayLike) -> np.ndarray:
    """Minimum distance between segments ``p0-p1`` and ``q0-q1`` (broadcast (..., 3)) -> (...).

    Minimum over candidates, each the distance of an actual pair of points (so never below the
    true minimum): the four end-point-to-segment distances (exact, well conditioned) and the
    closest pair of the infinite lines with both parameters clipped to [0, 1]. If the true closest
    pair has an end point in it, an end-point candidate is exact; otherwise both parameters are
    interior, the lines are not parallel and the line-line pair is exact. Parallel, nearly parallel
    and zero-length segments need no special case: the end-point candidates cover them.
    """
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    d1 = p1 - p0
    d2 = q1 - q0
    a = np.einsum('...i,...i->...', d1, d1)
    e = np.einsum('...i,...i->...', d2, d2)
    dist = np.minimum(
        np.minimum(_point_segment_distance(p0, q0, d2, e), _point_segment_distance(p1, q0, d2, e)),
        np.minimum(_point_segment_distance(q0, p0, d1, a), _point_segment_distance(q1, p0, d1, a)))
    w = p0 - q0
    b = np.einsum('...i,...i->...', d1, d2)
    c = np.einsum('...i,...i->...', d1, w)
    f = np.einsum('...i,...i->...', d2, w)
    denom = a * e - b * b
    ok = denom > 0.0
    with np.errstate(divide='ignore', invalid='ignore'):
        den = np.where(ok, denom, 1.0)
        s = np.clip(np.where(ok, (b * f - c * e) / den, 0.0), 0.0, 1.0)
        t = np.clip(np.where(ok, (a * f - b * c) / den, 0.0), 0.0, 1.0)
    diff = w + s[..., None] * d1 - t[..., None] * d2
    return np.minimum(dist, np.sqrt(np.einsum('...i,...i->...', diff, diff)))


def segment_rectangle_distance(p0: ArrayLike, p1: ArrayLike,
                               rect: Rectangle | ArrayLike) -> np.ndarray:
    """Exact minimum distance between segments ``p0-p1`` (..., 3) and a filled rectangle -> (...).

    ``rect`` is a :class:`Rectangle` or an array (..., 5) ``[x0, y_lo, y_hi, z_lo, z_hi]``
    broadcast against the segments' leading shape. Zero for a segment that touches or pierces
    the rectangle (including one lying in its plane across it).

    Method: along the segment ``p(s) = p0 + s (p1 - p0)``, ``s in [0, 1]``, the squared distance
    ``f(s) = (x(s) - x0)^2 + dist((y(s), z(s)), [y_lo, y_hi] x [z_lo, z_hi])^2`` is convex and,
    between the (at most 4) values of ``s`` where ``y(s)`` or ``z(s)`` crosses a bound, a
    quadratic. Its minimum over [0, 1] is at a breakpoint or at the clipped vertex of one piece's
    quadratic; ``f`` is evaluated exactly at all 6 + 5 candidates and the smallest taken. Each
    candidate is an actual point of the segment, so round-off can only raise the result, by
    O(eps^2) at a smooth minimum. A strict crossing of the plane inside the rectangle returns
    exactly 0. :func:`segment_rectangle_distance_by_edges` is a second, slower exact method.
    """
    x0, yl, yh, zl, zh = _rect_params(rect)
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    if p0.shape[-1] != 3 or p1.shape[-1] != 3:
        raise ValueError(f'p0, p1: expected shape (..., 3), got {p0.shape} and {p1.shape}')
    ex, ey, ez = p0[..., 0] - x0, p0[..., 1], p0[..., 2]
    ux = p1[..., 0] - p0[..., 0]
    uy = p1[..., 1] - p0[..., 1]
    uz = p1[..., 2] - p0[..., 2]
    shape = np.broadcast_shapes(ex.shape, np.shape(yl), np.shape(yh), np.shape(zl), np.shape(zh))
    ex, ey, ez, ux, uy, uz = (np.broadcast_to(v, shape)[..., None]
                              for v in (ex, ey, ez, ux, uy, uz))
    yl, yh, zl, zh = (np.broadcast_to(np.asarray(v, dtype=float), shape)[..., None]
                      for v in (yl, yh, zl, zh))

    # breakpoints in [0, 1]
    with np.errstate(divide='ignore', invalid='ignore'):
        ry = np.where(uy != 0.0, 1.0 / np.where(uy != 0.0, uy, 1.0), np.inf)
        rz = np.where(uz != 0.0, 1.0 / np.where(uz != 0.0, uz, 1.0), np.inf)
        brk = np.concatenate([
            np.zeros_like(ex), np.ones_like(ex),
            np.where(uy != 0.0, (yl - ey) * ry, 0.0), np.where(uy != 0.0, (yh - ey) * ry, 0.0),
            np.where(uz != 0.0, (zl - ez) * rz, 0.0), np.where(uz != 0.0, (zh - ez) * rz, 0.0),
        ], axis=-1)
    brk = np.sort(np.clip(brk, 0.0, 1.0), axis=-1)                 # (..., 6)
    lo, hi = brk[..., :-1], brk[..., 1:]                             # (..., 5) pieces
    mid = 0.5 * (lo + hi)
    # the active quadratic of each piece: f = A s^2 + Bc s + C
    ym = ey + mid * uy
    zm = ez + mid * uz
    act_y = (ym < yl) | (ym > yh)
    act_z = (zm < zl) | (zm > zh)
    oy = np.where(ym < yl, ey - yl, np.where(ym > yh, ey - yh, 0.0))  # y(s) - bound = oy + s uy
    oz = np.where(zm < zl, ez - zl, np.where(zm > zh, ez - zh, 0.0))
    A = ux * ux + np.where(act_y, uy * uy, 0.0) + np.where(act_z, uz * uz, 0.0)
    Bc = ux * ex + uy * oy + uz * oz                                  # half the linear term
    with np.errstate(divide='ignore', invalid='ignore'):
        vert = np.where(A > 0.0, -Bc / np.where(A > 0.0, A, 1.0), lo)
    vert = np.clip(vert, lo, hi)
    cand = np.concatenate([brk, vert], axis=-1)                       # (..., 11)
    # exact evaluation at every candidate
    x = ex + cand * ux
    y = ey + cand * uy
    z = ez + cand * uz
    dy = y - np.clip(y, yl, yh)
    dz = z - np.clip(z, zl, zh)
    dist = np.sqrt((x * x + dy * dy + dz * dz).min(axis=-1))
    # strict crossing of the plane inside the rectangle: exactly 0
    da = ex[..., 0]
    db = da + ux[..., 0]
    cross = (da * db) < 0.0
    with np.errstate(divide='ignore', invalid='ignore'):
        t = np.where(cross, da / np.where(cross, da - db, 1.0), 0.0)
    yc = ey[..., 0] + t * uy[..., 0]
    zc = ez[..., 0] + t * uz[..., 0]
    inside = cross & (yc >= yl[..., 0]) & (yc <= yh[..., 0]) & (zc >= zl[..., 0]) \
        & (zc <= zh[..., 0])
    return np.where(inside, 0.0, dist)


def segment_rectangle_distance_by_edges(p0: ArrayLike, p1: ArrayLike,
                                        rect: Rectangle | ArrayLike) -> np.ndarray:
    """Same as :func:`segment_rectangle_distance`, by a second exact method (slower).

    Minimum of the 2 end-point-to-rectangle and 4 segment-to-border-edge distances, 0 where the
    segment pierces the plane inside the rectangle (see the module docstring). Kept as an
    independent cross-check.
    """
    x0, yl, yh, zl, zh = _rect_params(rect)
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    if p0.shape[-1] != 3 or p1.shape[-1] != 3:
        raise ValueError(f'p0, p1: expected shape (..., 3), got {p0.shape} and {p1.shape}')
    # end points to the rectangle
    dist = np.minimum(point_rectangle_distance(p0, rect), point_rectangle_distance(p1, rect))
    # segment to the four border edges
    x0b, ylb, yhb, zlb, zhb = (np.asarray(v, dtype=float) for v in (x0, yl, yh, zl, zh))
    shape = np.broadcast_shapes(x0b.shape, ylb.shape, yhb.shape, zlb.shape, zhb.shape)

    def corner(y: np.ndarray, z: np.ndarray):
        return np.stack(np.broadcast_arrays(x0b, y, z), axis=-1).reshape(shape + (3,))

    c = [corner(ylb, zlb), corner(yhb, zlb), corner(yhb, zhb), corner(ylb, zhb)]
    for i in range(4):
        dist = np.minimum(dist, segment_segment_distance(p0, p1, c[i], c[(i + 1) % 4]))
    # strict crossing of the plane inside the rectangle
    da = p0[..., 0] - x0
    db = p1[..., 0] - x0
    cross = (da * db) < 0.0
    with np.errstate(divide='ignore', invalid='ignore'):
        t = np.where(cross, da / np.where(cross, da - db, 1.0), 0.0)
    y = p0[..., 1] + t * (p1[..., 1] - p0[..., 1])
    z = p0[..., 2] + t * (p1[..., 2] - p0[..., 2])
    inside = cross & (y >= yl) & (y <= yh) & (z >= zl) & (z <= zh)
    return np.where(inside, 0.0, dist)
