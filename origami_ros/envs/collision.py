"""Collision of the arm with rectangular obstacles and boxes.

Reference: ``docs/spec/model.md``, "Obstacles and collision"; boxes: ``docs/spec/tasks.md``,
"Any scene" (:class:`Box`, :func:`segment_box_distance`; a scene of boxes is read by
:mod:`origami_ros.envs.scene`). :func:`in_collision`, :func:`min_distance`,
:func:`min_clearance` and :func:`arm_obstacle_distance` take rectangles, boxes or a scene
(anything :func:`box_arrays` takes); a rectangle is a box 0 thick in x and gives the same
answer.

Pure numpy, vectorised over any leading batch shape, no rclpy. The obstacles and their exact
distances to points and segments are in :mod:`origami_ros.envs.rectangles` and
:mod:`origami_ros.envs.boxes` (re-exported here). These functions are the reference and the
API for one-off checks; the hot loops call compiled equivalents that give the same answers:
:mod:`origami_ros.envs.segment_kernels` (:func:`arm_segments`' segments, bit for bit),
:mod:`origami_ros.envs.arm_kernels` (:func:`in_collision` at several clearances, the training
env) and :mod:`origami_ros.envs.clearance_kernels` (:func:`min_distance`, the planner).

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
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from origami_ros.envs.boxes import (
    BOX_COLS,
    Box,
    box_arrays,
    box_poses,
    box_world_bounds,
    point_box_distance,
    segment_box_distance,
    segment_box_distance_numpy,
)
from origami_ros.envs.rectangles import (
    Rectangle,
    obstacle_arrays,
    point_rectangle_distance,
    segment_rectangle_distance,
    segment_rectangle_distance_by_edges,
    segment_segment_distance,
)
from origami_ros.locate import config_defaults, load_config

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = [
    'Rectangle', 'ArmGeometry', 'segment_rectangle_distance',
    'segment_rectangle_distance_by_edges', 'segment_segment_distance',
    'point_rectangle_distance', 'plate_pose_array', 'arm_segments', 'arm_obstacle_distance',
    'min_distance',
    'min_clearance', 'in_collision', 'obstacle_arrays', 'Box', 'box_arrays',
    'segment_box_distance', 'segment_box_distance_numpy', 'point_box_distance',
    'box_world_bounds', 'box_poses', 'BOX_COLS',
]


@dataclass(frozen=True)
@config_defaults('model')
class ArmGeometry:
    """Geometry constants the collision check needs (mm), defaults from ``config/model.yaml``.

    The defaults are the file's keys ``r``, ``plate_thickness``, ``protrusion``,
    ``outline_margin``, ``clearance`` as read on import; ``from_config`` reads them again.
    """

    r: float
    plate_thickness: float
    protrusion: float
    outline_margin: float
    clearance: float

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



# --------------------------------------------------------------------------------------------
# the arm's segments
# --------------------------------------------------------------------------------------------

_THETA = 2.0 * np.pi * np.arange(3) / 3.0
# the unit joint directions [cos, sin, 0] of the three faces, (3 xyz, 3 k); segment_kernels'
# compiled builder multiplies by the same array (its segments are these bit for bit)
UNIT_JOINT_DIRECTIONS = np.stack([np.cos(_THETA), np.sin(_THETA), np.zeros(3)])
_NEXT = np.array([1, 2, 0])                                          # k -> k + 1


def plate_pose_array(plate_poses: ArrayLike) -> np.ndarray:
    """``plate_poses`` as a float64 array of shape (..., N+1, 4, 4), N >= 1, or a clear error.

    The one shape check of both segment builders (:func:`arm_segments` and
    :func:`origami_ros.envs.segment_kernels.arm_segments_exact`), so they refuse the same
    inputs with the same message.

    Raises:
        ValueError: the shape is not (..., N+1, 4, 4) with N >= 1.
    """
    T = np.asarray(plate_poses, dtype=np.float64)
    if T.ndim < 3 or T.shape[-2:] != (4, 4) or T.shape[-3] < 2:
        raise ValueError('plate_poses: expected shape (..., N+1, 4, 4) with N >= 1, '
                         f'got {T.shape}')
    return T


def arm_segments(plate_poses: ArrayLike, geometry: ArmGeometry | None = None, *,
                 r: float | None = None,
                 plate_thickness: float | None = None, protrusion: float | None = None,
                 outline_margin: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """All segments of the arm from its plate poses.

    Args:
        plate_poses: (..., N+1, 4, 4) world transforms of every plate's bottom-face centre,
            base plate first (as ``Equilibrium.plate_poses``).
        geometry: defaults to the spec's values; the keyword arguments ``r``,
            ``plate_thickness``, ``protrusion`` and ``outline_margin`` override single fields.
        r: joint-point radius (mm), overriding ``geometry``'s.
        plate_thickness: plate thickness (mm), overriding ``geometry``'s.
        protrusion: joint protrusion (mm), overriding ``geometry``'s.
        outline_margin: plate outline margin beyond ``r`` (mm), overriding ``geometry``'s.

    Returns:
        ``(p0, p1)``, each (..., M, 3) with M = 6 N + 3 (N + 1): the end points of every
        segment, in the order given in the module docstring.
    """
    g = geometry or ArmGeometry()
    r = g.r if r is None else float(r)
    plate = g.plate_thickness if plate_thickness is None else float(plate_thickness)
    prot = g.protrusion if protrusion is None else float(protrusion)
    margin = g.outline_margin if outline_margin is None else float(outline_margin)

    T = plate_pose_array(plate_poses)
    n = T.shape[-3] - 1
    lead = T.shape[:-3]
    # every point is a plate frame's origin, plus an offset along its z, plus a multiple of the
    # unit joint directions u_k = R [cos θ_k, sin θ_k, 0]
    R = T[..., :3, :3]
    U = np.swapaxes(R @ UNIT_JOINT_DIRECTIONS, -1, -2)        # (..., N+1, 3 k, 3 xyz)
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


def arm_obstacle_distance(plate_poses: ArrayLike, obstacles: Any,
                          geometry: ArmGeometry | None = None) -> np.ndarray:
    """Distance of every arm segment to every obstacle (rectangles or boxes): (..., M, K)."""
    obs = box_arrays(obstacles)
    p0, p1 = arm_segments(plate_poses, geometry)
    return segment_box_distance(p0[..., None, :], p1[..., None, :], obs)


def _aabb_lower_bound(p0: np.ndarray, p1: np.ndarray, blo: np.ndarray, bhi: np.ndarray):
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


def min_distance(plate_poses: ArrayLike, obstacles: Any,
                 geometry: ArmGeometry | None = None) -> np.ndarray:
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


def min_clearance(plate_poses: ArrayLike, obstacles: Any, clearance: float | None = None,
                  geometry: ArmGeometry | None = None) -> np.ndarray:
    """Margin to collision (mm), (...): ``min_distance - clearance``; negative means collision.

    ``clearance`` defaults to ``geometry.clearance`` (1 mm, the link radius).
    """
    g = geometry or ArmGeometry()
    c = g.clearance if clearance is None else float(clearance)
    return min_distance(plate_poses, obstacles, g) - c


def in_collision(plate_poses: ArrayLike, obstacles: Any, clearance: float | None = None,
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
