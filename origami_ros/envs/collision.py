"""Collision of the arm with rectangular obstacles and boxes.

Reference: ``docs/spec/model.md``, "Obstacles and collision"; boxes: ``docs/spec/tasks.md``,
"Any scene" (:class:`Box`, :func:`segment_box_distance`; a scene of boxes is read by
:mod:`origami_ros.envs.scene`). :func:`in_collision`, :func:`min_distance`,
:func:`min_clearance` and :func:`arm_obstacle_distance` take rectangles, boxes or a scene
(anything :func:`box_arrays` takes); a rectangle is a box 0 thick in x and gives the same
answer.

Pure numpy, vectorised over any leading batch shape, no rclpy.

An obstacle is a filled rectangle in a plane ``x = x0`` spanning ``y in [y_lo, y_hi]``,
``z in [z_lo, z_hi]``. The arm collides with it when any of its segments comes *strictly*
closer than the clearance (default 1 mm, the link radius) to the rectangle; a segment exactly at
the clearance does not collide.

Segments of the arm (:func:`arm_segments`), derived from the plate poses a solve returns
(``plate_poses`` (..., N+1, 4, 4), world transforms of each plate's bottom-face centre, base
first):

* module ``j``'s bottom joint frame is plate ``j-1``'s pose lifted by ``plate_thickness +
  protrusion`` (3.5 mm) along its own z. For ``j = 1`` this is the spec's "world lifted by 3.5 mm"
  (the base plate's pose is the world frame); for ``j >= 2`` it is "module ``j-1``'s top joint
  frame lifted by 5.5 mm", because plate ``j-1`` is that top frame lifted by 2 mm;
* module ``j``'s top joint frame is plate ``j``'s pose lowered by ``protrusion`` (2 mm);
* joint points ``P_k`` (bottom frame) and ``Q_k`` (top frame) are ``r [cos θ_k, sin θ_k, 0]``,
  ``θ_k = 2π(k-1)/3``;
* per module: vertical links ``P_k - Q_k``; diagonal chords ``P_{k+1} - Q_k`` in odd
  (counter-clockwise) modules and ``P_k - Q_{k+1}`` in even (clockwise) ones;
* per plate (base included): the three edges of its outline, a triangle of circumradius
  ``r + outline_margin`` in the plate's mid-plane (``plate_thickness / 2`` above its bottom face),
  vertices in the directions of the plate's joint points (the plate frame's x points at joint
  point 1, as every joint frame's does).

Order of the segments, for ``N`` modules (``M = 6 N + 3 (N + 1)`` in total): for each module
``j = 1..N`` its 3 vertical links (k = 1..3) then its 3 diagonals (face k = 1..3); then for each
plate ``0..N`` its 3 outline edges (vertex k to vertex k+1).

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

import numpy as np
from numba import njit

from origami_ros.locate import load_config

__all__ = [
    'Rectangle', 'ArmGeometry', 'segment_rectangle_distance',
    'segment_rectangle_distance_by_edges', 'segment_segment_distance',
    'point_rectangle_distance', 'arm_segments', 'arm_obstacle_distance', 'min_distance',
    'min_clearance', 'in_collision', 'obstacle_arrays', 'Box', 'box_arrays',
    'segment_box_distance', 'segment_box_distance_numpy', 'point_box_distance',
    'box_world_bounds', 'box_poses', 'BOX_COLS',
]


@dataclass(frozen=True)
class Rectangle:
    """Filled rectangle in the plane ``x = x0``: ``y in [y_lo, y_hi]``, ``z in [z_lo, z_hi]``."""

    x0: float
    y_lo: float
    y_hi: float
    z_lo: float
    z_hi: float

    def __post_init__(self):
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


@dataclass(frozen=True)
class ArmGeometry:
    """Geometry constants the collision check needs (mm), defaults from the spec.

    ``from_config`` reads them from ``config/model.yaml`` (keys ``r``, ``plate_thickness``,
    ``protrusion``, ``outline_margin``, ``clearance``).
    """

    r: float = 17.8979
    plate_thickness: float = 1.5
    protrusion: float = 2.0
    outline_margin: float = 3.0
    clearance: float = 1.0

    @classmethod
    def from_mapping(cls, cfg: Mapping) -> ArmGeometry:
        """Geometry from a mapping; keys that are missing keep their defaults.

        Args:
            cfg: mapping with any of ``r``, ``plate_thickness``, ``protrusion``,
                ``outline_margin``, ``clearance`` (mm).

        Returns:
            The geometry.
        """
        kw = {k: float(cfg[k]) for k in ('r', 'plate_thickness', 'protrusion', 'outline_margin',
                                         'clearance') if k in cfg}
        return cls(**kw)

    @classmethod
    def from_config(cls, name: str = 'model') -> ArmGeometry:
        """Geometry from a config file (``config/<name>.yaml``, see :meth:`from_mapping`)."""
        return cls.from_mapping(load_config(name))


def obstacle_arrays(obstacles) -> np.ndarray:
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


def _rect_params(rect):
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

def point_rectangle_distance(p: np.ndarray, rect) -> np.ndarray:
    """Distance of points ``p`` (..., 3) to a filled rectangle -> (...)."""
    x0, yl, yh, zl, zh = _rect_params(rect)
    p = np.asarray(p, dtype=float)
    dx = p[..., 0] - x0
    dy = p[..., 1] - np.clip(p[..., 1], yl, yh)
    dz = p[..., 2] - np.clip(p[..., 2], zl, zh)
    return np.sqrt(dx * dx + dy * dy + dz * dz)


def _point_segment_distance(x, q0, d, dd):
    """Distance of points x to segments q0 + t d, t in [0, 1]; dd = d.d (may be 0)."""
    w = x - q0
    with np.errstate(divide='ignore', invalid='ignore'):
        wd = np.einsum('...i,...i->...', w, d)
        t = np.where(dd > 0.0, wd / np.where(dd > 0.0, dd, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    diff = w - t[..., None] * d
    return np.sqrt(np.einsum('...i,...i->...', diff, diff))


def segment_segment_distance(p0, p1, q0, q1) -> np.ndarray:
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


def segment_rectangle_distance(p0, p1, rect) -> np.ndarray:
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


def segment_rectangle_distance_by_edges(p0, p1, rect) -> np.ndarray:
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

    def corner(y, z):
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


# --------------------------------------------------------------------------------------------
# boxes (scenes, docs/spec/tasks.md "Any scene")
# --------------------------------------------------------------------------------------------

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

    def __post_init__(self):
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


def _rect_to_box_row(r) -> np.ndarray:
    """A rectangle row ``[x0, y_lo, y_hi, z_lo, z_hi]`` as an unturned box row (exact)."""
    x0, yl, yh, zl, zh = (float(v) for v in r)
    return np.array([0.0, 0.0, 0.0, 1.0, 0.0, x0, x0, yl, yh, zl, zh])


def box_arrays(obstacles) -> np.ndarray:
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


def box_poses(boxes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centres (K, 3) mm, full sizes (K, 3) mm and turns about z (K,) rad of boxes (drawing)."""
    b = box_arrays(boxes)
    lo, hi = b[:, [5, 7, 9]], b[:, [6, 8, 10]]
    cl = 0.5 * (lo + hi)
    c, s = b[:, 3], b[:, 4]
    centre = np.stack([b[:, 0] + c * cl[:, 0] - s * cl[:, 1],
                       b[:, 1] + s * cl[:, 0] + c * cl[:, 1], b[:, 2] + cl[:, 2]], axis=1)
    return centre, hi - lo, np.arctan2(s, c)


def box_world_bounds(boxes) -> tuple[np.ndarray, np.ndarray]:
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


def _to_local(p, b):
    """World points p (..., 3) in the frames of box rows b (..., 11): three arrays (...)."""
    px = p[..., 0] - b[..., 0]
    py = p[..., 1] - b[..., 1]
    c, s = b[..., 3], b[..., 4]
    return c * px + s * py, c * py - s * px, p[..., 2] - b[..., 2]


def point_box_distance(p, boxes) -> np.ndarray:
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


def segment_box_distance_numpy(p0, p1, boxes) -> np.ndarray:
    """:func:`segment_box_distance` vectorised in numpy (same method; kept as a cross-check)."""
    b = np.asarray(boxes, dtype=float)
    if b.shape[-1] != BOX_COLS:
        b = box_arrays(boxes)
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    if p0.shape[-1] != 3 or p1.shape[-1] != 3:
        raise ValueError(f'p0, p1: expected shape (..., 3), got {p0.shape} and {p1.shape}')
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
def _seg_box_kernel(p0, p1, b, out):  # pragma: no cover - compiled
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


def segment_box_distance(p0, p1, boxes) -> np.ndarray:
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
    b = np.asarray(boxes, dtype=float)
    if b.shape[-1] != BOX_COLS:
        b = box_arrays(boxes)
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    if p0.shape[-1] != 3 or p1.shape[-1] != 3:
        raise ValueError(f'p0, p1: expected shape (..., 3), got {p0.shape} and {p1.shape}')
    shape = np.broadcast_shapes(p0.shape[:-1], p1.shape[:-1], b.shape[:-1])
    f0 = np.ascontiguousarray(np.broadcast_to(p0, shape + (3,))).reshape(-1, 3)
    f1 = np.ascontiguousarray(np.broadcast_to(p1, shape + (3,))).reshape(-1, 3)
    fb = np.ascontiguousarray(np.broadcast_to(b, shape + (BOX_COLS,))).reshape(-1, BOX_COLS)
    out = np.empty(f0.shape[0])
    _seg_box_kernel(f0, f1, fb, out)
    return out.reshape(shape)


# --------------------------------------------------------------------------------------------
# the arm's segments
# --------------------------------------------------------------------------------------------

_THETA = 2.0 * np.pi * np.arange(3) / 3.0
_UNIT_T = np.stack([np.cos(_THETA), np.sin(_THETA), np.zeros(3)])   # (3 xyz, 3 k)
_NEXT = np.array([1, 2, 0])                                          # k -> k + 1


def arm_segments(plate_poses, geometry: ArmGeometry | None = None, *, r: float | None = None,
                 plate_thickness: float | None = None, protrusion: float | None = None,
                 outline_margin: float | None = None):
    """All segments of the arm from its plate poses.

    Parameters
    ----------
    plate_poses : (..., N+1, 4, 4)
        World transforms of every plate's bottom-face centre, base plate first (as
        ``Equilibrium.plate_poses``).
    geometry : ArmGeometry, optional
        Defaults to the spec's values; keyword arguments override single fields.

    Returns:
    -------
    p0, p1 : (..., M, 3), M = 6 N + 3 (N + 1)
        End points of every segment, in the order given in the module docstring.
    """
    g = geometry or ArmGeometry()
    r = g.r if r is None else float(r)
    plate = g.plate_thickness if plate_thickness is None else float(plate_thickness)
    prot = g.protrusion if protrusion is None else float(protrusion)
    margin = g.outline_margin if outline_margin is None else float(outline_margin)

    T = np.asarray(plate_poses, dtype=float)
    if T.ndim < 3 or T.shape[-2:] != (4, 4) or T.shape[-3] < 2:
        raise ValueError('plate_poses: expected shape (..., N+1, 4, 4) with N >= 1, '
                         f'got {T.shape}')
    n = T.shape[-3] - 1
    lead = T.shape[:-3]
    # every point is a plate frame's origin, plus an offset along its z, plus a multiple of the
    # unit joint directions u_k = R [cos θ_k, sin θ_k, 0]
    R = T[..., :3, :3]
    U = np.swapaxes(R @ _UNIT_T, -1, -2)        # (..., N+1, 3 k, 3 xyz)
    o = T[..., None, :3, 3]                      # (..., N+1, 1, 3)
    ez = R[..., None, :, 2]                      # (..., N+1, 1, 3)
    P = o[..., :-1, :, :] + (plate + prot) * ez[..., :-1, :, :] + r * U[..., :-1, :, :]
    Q = o[..., 1:, :, :] - prot * ez[..., 1:, :, :] + r * U[..., 1:, :, :]   # (..., N, 3, 3)
    ccw = (np.arange(n) % 2 == 0)[:, None, None]       # module j = idx + 1 odd
    diag_lo = np.where(ccw, P[..., _NEXT, :], P)       # P_{k+1} | P_k
    diag_hi = np.where(ccw, Q, Q[..., _NEXT, :])       # Q_k     | Q_{k+1}
    mod0 = np.concatenate([P, diag_lo], axis=-2).reshape(lead + (6 * n, 3))
    mod1 = np.concatenate([Q, diag_hi], axis=-2).reshape(lead + (6 * n, 3))
    V = o + (0.5 * plate) * ez + (r + margin) * U     # (..., N+1, 3, 3) outline vertices
    out0 = V.reshape(lead + (3 * (n + 1), 3))
    out1 = V[..., _NEXT, :].reshape(lead + (3 * (n + 1), 3))
    return (np.concatenate([mod0, out0], axis=-2), np.concatenate([mod1, out1], axis=-2))


def arm_obstacle_distance(plate_poses, obstacles,
                          geometry: ArmGeometry | None = None) -> np.ndarray:
    """Distance of every arm segment to every obstacle (rectangles or boxes): (..., M, K)."""
    obs = box_arrays(obstacles)
    p0, p1 = arm_segments(plate_poses, geometry)
    return segment_box_distance(p0[..., None, :], p1[..., None, :], obs)


def _aabb_lower_bound(p0, p1, blo, bhi):
    """Distance of each segment's bounding box to each obstacle's bounds: (..., M, K).

    ``blo, bhi`` (K, 3): the obstacles' world bounds. A lower bound of the exact distance.
    """
    lo = np.minimum(p0, p1)
    hi = np.maximum(p0, p1)
    sq = 0.0
    for i in range(3):   # per axis: tiny trailing-axis reductions are slow in numpy
        g = np.maximum(np.maximum(blo[:, i] - hi[..., i, None], lo[..., i, None] - bhi[:, i]),
                       0.0)
        sq = sq + g * g
    return np.sqrt(sq)


def min_distance(plate_poses, obstacles, geometry: ArmGeometry | None = None) -> np.ndarray:
    """Smallest segment-to-obstacle distance (mm), (...); ``inf`` without obstacles.

    ``obstacles``: rectangles or boxes (anything :func:`box_arrays` takes). Exact; segments
    whose bounding box is farther from an obstacle's bounds than the nearest segment end point
    are skipped (they cannot hold the minimum).
    """
    obs = box_arrays(obstacles)
    p0, p1 = arm_segments(plate_poses, geometry)
    lead = p0.shape[:-2]
    if obs.shape[0] == 0:
        return np.full(lead, np.inf)
    p0 = p0.reshape((-1,) + p0.shape[-2:])
    p1 = p1.reshape((-1,) + p1.shape[-2:])
    ub = np.minimum(point_box_distance(p0[..., None, :], obs),
                    point_box_distance(p1[..., None, :], obs)).min(axis=(-2, -1))
    lb = _aabb_lower_bound(p0, p1, *box_world_bounds(obs))
    mask = lb <= (ub * (1 + 1e-12) + 1e-12)[:, None, None]
    out = np.full(lb.shape, np.inf)
    b, m, k = np.nonzero(mask)
    out[b, m, k] = segment_box_distance(p0[b, m], p1[b, m], obs[k])
    return np.minimum(out.min(axis=(-2, -1)), ub).reshape(lead)


def min_clearance(plate_poses, obstacles, clearance: float | None = None,
                  geometry: ArmGeometry | None = None) -> np.ndarray:
    """Margin to collision (mm), (...): ``min_distance - clearance``; negative means collision.

    ``clearance`` defaults to ``geometry.clearance`` (1 mm, the link radius).
    """
    g = geometry or ArmGeometry()
    c = g.clearance if clearance is None else float(clearance)
    return min_distance(plate_poses, obstacles, g) - c


def in_collision(plate_poses, obstacles, clearance: float | None = None,
                 geometry: ArmGeometry | None = None) -> np.ndarray:
    """Whether any segment comes strictly closer than ``clearance`` to any obstacle: bool (...).

    ``obstacles``: rectangles or boxes (anything :func:`box_arrays` takes). Same answer as
    ``min_clearance(...) < 0``; exact distances are computed only for segments whose bounding
    box comes within the clearance of an obstacle's bounds.
    """
    g = geometry or ArmGeometry()
    c = g.clearance if clearance is None else float(clearance)
    obs = box_arrays(obstacles)
    p0, p1 = arm_segments(plate_poses, g)
    lead = p0.shape[:-2]
    if obs.shape[0] == 0:
        return np.zeros(lead, dtype=bool)
    p0 = p0.reshape((-1,) + p0.shape[-2:])
    p1 = p1.reshape((-1,) + p1.shape[-2:])
    lb = _aabb_lower_bound(p0, p1, *box_world_bounds(obs))
    b, m, k = np.nonzero(lb < c * (1 + 1e-12) + 1e-12)
    hit = np.zeros(p0.shape[0], dtype=bool)
    if b.size:
        close = segment_box_distance(p0[b, m], p1[b, m], obs[k]) < c
        hit[b[close]] = True
    return hit.reshape(lead)
