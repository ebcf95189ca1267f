"""The arm as a Foxglove 3-D scene, built from its state (pure: no rclpy, no network).

:class:`ArmScene` keeps the latest state of one arm (plate poses, VSJ stiffness and temperature,
goal, the tip's trail) and builds from it

* :meth:`ArmScene.scene_update`: a ``SceneUpdate`` with the entities

  ============  ===========================================================================
  ``links``     the 3 vertical links of every module (``LINE_LIST``)
  ``chords``    the 3 diagonal VSJ chords of every module, each coloured by its VSJ's stiffness
                (default) or temperature: blue = rigid / cold ... red = soft / hot, on the
                scale in the entity's metadata (``scale_min``, ``scale_max``)
  ``plates``    the outline of every plate, base included
  ``tip``       a 4 mm sphere at the tip
  ``trail``     the tip's last ``trail_length`` positions (``LINE_STRIP``)
  ``goal``      a 6 mm sphere at the goal (when there is one)
  ``obstacles`` the task's walls or the scene's boxes (walls 0.5 mm thick); sent with no cubes
                when there are none, so that a viewer clears boxes a new scene removed
  ============  ===========================================================================

* :meth:`ArmScene.frame_transforms`: ``base_link`` (``frame_id``) to ``plate_0 .. plate_N`` and
  ``tip``;
* the plot-friendly channels: :func:`tip_goal_distance`, :func:`tendon_state`, :func:`vsj_state`.

Everything is a plain ``dict`` in the field layout of the ROS 2 ``foxglove_msgs`` types
(:mod:`origami_ros.viz.foxglove_msgs`; ``builtin_interfaces`` time stamps, ``sec`` /
``nanosec``), which the recorder writes as CDR as it is and :mod:`origami_ros.viz.sdk` turns into
the Foxglove SDK's protobuf messages for the live view. Units: metres, as on the ROS topics.

Segment geometry is :func:`origami_ros.envs.collision.arm_segments` (the collision check's), so
what is drawn is what collides.
"""
from __future__ import annotations

import collections
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from origami_ros.envs.collision import ArmGeometry, arm_segments, box_arrays, box_poses
from origami_ros.units import MM

__all__ = ['ArmScene', 'ColourScale', 'STIFFNESS_SCALE', 'TEMPERATURE_SCALE', 'pose_matrix',
           'tip_goal_distance', 'tendon_state', 'vsj_state', 'stamp']


LINE_STRIP, LINE_LIST = 0, 2
LINK_RGBA = (0.9, 0.6, 0.1, 1.0)
PLATE_RGBA = (0.3, 0.5, 0.9, 1.0)
TIP_RGBA = (1.0, 1.0, 1.0, 1.0)
TRAIL_RGBA = (0.2, 0.8, 1.0, 0.9)
GOAL_RGBA = (0.1, 0.8, 0.2, 0.8)
OBSTACLE_RGBA = (0.8, 0.1, 0.1, 0.5)


class ColourScale:
    """A linear blue-to-red colour scale.

    Args:
        lo: value drawn blue.
        hi: value drawn red (values outside ``[lo, hi]`` are clipped).
        reverse: draw ``lo`` red and ``hi`` blue instead.
        label: what the value is (written to the entity's metadata).
    """

    def __init__(self, lo: float, hi: float, *, reverse: bool = False, label: str = ''):
        if not hi > lo:
            raise ValueError(f'colour scale: need lo < hi, got {lo}, {hi}')
        self.lo, self.hi, self.reverse, self.label = float(lo), float(hi), reverse, label

    def fraction(self, v: np.ndarray) -> np.ndarray:
        """Position on the scale, 0 = blue, 1 = red.

        Args:
            v: values, any shape.

        Returns:
            Fractions in [0, 1], same shape.
        """
        f = np.clip((np.asarray(v, float) - self.lo) / (self.hi - self.lo), 0.0, 1.0)
        return 1.0 - f if self.reverse else f

    def rgba(self, v: np.ndarray) -> np.ndarray:
        """Colours of values.

        Args:
            v: values, shape (K,).

        Returns:
            (K, 4) RGBA in [0, 1]: red = fraction, blue = 1 - fraction, a little green in the
            middle so mid-scale is not grey.
        """
        f = self.fraction(v).reshape(-1)
        return np.stack([f, 0.3 * (1.0 - np.abs(2.0 * f - 1.0)), 1.0 - f, np.ones_like(f)], 1)


# rigid (high stiffness) blue, soft red; the thermoplastic's range (config/thermal.yaml)
STIFFNESS_SCALE = ColourScale(0.4, 2.5, reverse=True, label='VSJ stiffness (model units)')
TEMPERATURE_SCALE = ColourScale(25.0, 90.0, label='VSJ temperature (degC)')


def stamp(ns: int) -> dict[str, int]:
    """A ``builtin_interfaces/Time`` dict.

    Args:
        ns: time, ns since the epoch.

    Returns:
        ``{'sec', 'nanosec'}``.
    """
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {'sec': sec, 'nanosec': nsec}


def _xyz(p: Sequence[float]) -> dict[str, float]:
    return {'x': float(p[0]), 'y': float(p[1]), 'z': float(p[2])}


def _rgba(c: Sequence[float]) -> dict[str, float]:
    return {'r': float(c[0]), 'g': float(c[1]), 'b': float(c[2]), 'a': float(c[3])}


_IDENTITY_POSE = {'position': _xyz((0, 0, 0)),
                  'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}}


def pose_matrix(position: Sequence[float], orientation_xyzw: Sequence[float]) -> np.ndarray:
    """Homogeneous transform of a pose.

    Args:
        position: (3,) translation.
        orientation_xyzw: (4,) quaternion ``x, y, z, w`` (normalised here).

    Returns:
        (4, 4) transform.
    """
    T = np.eye(4)
    q = np.asarray(orientation_xyzw, float)
    T[:3, :3] = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
    T[:3, 3] = np.asarray(position, float)
    return T


def _line(kind: int, a: np.ndarray, b: np.ndarray | None, width: float,
          rgba: Sequence[float] | None = None, colours: np.ndarray | None = None) -> dict:
    if b is None:
        pts = np.asarray(a, float).reshape(-1, 3)
    else:
        pts = np.stack([np.asarray(a, float), np.asarray(b, float)], 1).reshape(-1, 3)
    return {'type': kind, 'pose': _IDENTITY_POSE, 'thickness': float(width),
            'scale_invariant': False, 'points': [_xyz(p) for p in pts],
            'color': _rgba(rgba if rgba is not None else (1, 1, 1, 1)),
            'colors': [] if colours is None else [_rgba(c) for c in colours], 'indices': []}


def _shape(centre: Sequence[float], size: Sequence[float], rgba: Sequence[float]) -> dict:
    return {'pose': {'position': _xyz(centre), 'orientation': _IDENTITY_POSE['orientation']},
            'size': _xyz(size), 'color': _rgba(rgba)}


class ArmScene:
    """The latest state of one arm and the scene built from it.

    Args:
        n_modules: number of modules N.
        frame_id: frame of the scene (the arm's base, the topics' ``frame_id``).
        colour_by: ``'stiffness'`` or ``'temperature'``: what colours the VSJ chords.
        obstacles: the task's obstacles or a scene's boxes (anything
            :func:`~origami_ros.envs.collision.box_arrays` takes), mm.
        goal: goal position (3,), m, or None.
        trail_length: tip positions kept for the trail.
        geometry: arm geometry (mm) for the segments.

    Raises:
        ValueError: bad ``colour_by`` or obstacles.
    """

    def __init__(self, n_modules: int = 5, *, frame_id: str = 'base_link',
                 colour_by: str = 'stiffness', obstacles: Any = None,
                 goal: Sequence[float] | None = None, trail_length: int = 500,
                 geometry: ArmGeometry | None = None):
        if colour_by not in ('stiffness', 'temperature'):
            raise ValueError(f"colour_by must be 'stiffness' or 'temperature', got {colour_by!r}")
        self.n = int(n_modules)
        self.frame_id = frame_id
        self.colour_by = colour_by
        self.geometry = geometry or ArmGeometry()
        self.set_obstacles(obstacles)
        self.goal = None if goal is None else np.asarray(goal, float).reshape(3)
        self.plate_poses: np.ndarray | None = None          # (N+1, 4, 4), m
        self.stiffness: np.ndarray | None = None            # (3N,)
        self.temperature: np.ndarray | None = None          # (3N,), degC
        self.trail: collections.deque = collections.deque(maxlen=int(trail_length))

    # -- state ---------------------------------------------------------------------------
    def set_obstacles(self, obstacles: Any) -> None:
        """Replace the obstacles (a new scene): rectangles, boxes or a scene, mm."""
        self.obstacles_mm = box_arrays(obstacles)

    def set_plate_poses(self, poses: Iterable[Any]) -> None:
        """Set the plate poses from ``geometry_msgs/Pose``-like objects (``position.x``, ...).

        Args:
            poses: N+1 poses (bottom-face centres, base first), m.

        Raises:
            ValueError: wrong count or not finite.
        """
        mats = [pose_matrix((p.position.x, p.position.y, p.position.z),
                            (p.orientation.x, p.orientation.y, p.orientation.z,
                             p.orientation.w)) for p in poses]
        T = np.asarray(mats, float).reshape(-1, 4, 4)
        if T.shape[0] != self.n + 1 or not np.isfinite(T).all():
            raise ValueError(f'plate poses: expected {self.n + 1} finite poses, got '
                             f'{T.shape[0]}')
        self.plate_poses = T

    def set_plate_matrices(self, T: np.ndarray) -> None:
        """Set the plate poses from transforms.

        Args:
            T: (N+1, 4, 4) transforms, translations in m.
        """
        self.plate_poses = np.asarray(T, float).reshape(self.n + 1, 4, 4).copy()

    def set_stiffness(self, s: Sequence[float]) -> None:
        """Set the VSJ stiffness, (3N,) model units (ignored when the length is wrong)."""
        a = np.asarray(s, float).reshape(-1)
        if a.shape == (3 * self.n,) and np.isfinite(a).all():
            self.stiffness = a

    def set_temperature(self, t: Sequence[float]) -> None:
        """Set the VSJ temperatures, (3N,) degC (ignored when the length is wrong)."""
        a = np.asarray(t, float).reshape(-1)
        if a.shape == (3 * self.n,) and np.isfinite(a).all():
            self.temperature = a

    def set_goal(self, goal: Sequence[float] | None) -> None:
        """Set the goal position, (3,) m, or None."""
        self.goal = None if goal is None else np.asarray(goal, float).reshape(3)

    def add_tip(self, tip: Sequence[float]) -> None:
        """Append a tip position, (3,) m, to the trail."""
        a = np.asarray(tip, float).reshape(3)
        if np.isfinite(a).all():
            self.trail.append(a)

    # -- building ------------------------------------------------------------------------
    def chord_values(self) -> tuple[np.ndarray | None, ColourScale]:
        """The values colouring the chords and their scale.

        Returns:
            ``((3N,) values or None when not known yet, scale)``.
        """
        if self.colour_by == 'temperature':
            return self.temperature, TEMPERATURE_SCALE
        return self.stiffness, STIFFNESS_SCALE

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """End points of every arm segment (order of :func:`arm_segments`), m.

        Returns:
            ``(p0, p1)``, each (6N + 3(N+1), 3).
        """
        T = self.plate_poses.copy()
        T[:, :3, 3] /= MM
        p0, p1 = arm_segments(T, self.geometry)
        return p0 * MM, p1 * MM

    def _entity(self, ns: int, eid: str, **prims: list) -> dict:
        e = {'timestamp': stamp(ns), 'frame_id': self.frame_id, 'id': eid,
             'lifetime': {'sec': 0, 'nanosec': 0}, 'frame_locked': False, 'metadata': []}
        for key in ('arrows', 'cubes', 'spheres', 'cylinders', 'lines', 'triangles', 'texts',
                    'models'):
            e[key] = prims.get(key, [])
        return e

    def scene_update(self, ns: int) -> dict:
        """The scene now.

        Args:
            ns: time stamp, ns since the epoch.

        Returns:
            A ``foxglove_msgs/msg/SceneUpdate`` dict (no entities before the first plate
            poses).
        """
        ents = []
        if self.plate_poses is not None:
            p0, p1 = self.segments()
            n6 = 6 * self.n
            mod_a = p0[:n6].reshape(self.n, 2, 3, 3)     # module, (links, chords), k, xyz
            mod_b = p1[:n6].reshape(self.n, 2, 3, 3)
            ents.append(self._entity(ns, 'links', lines=[_line(
                LINE_LIST, mod_a[:, 0].reshape(-1, 3), mod_b[:, 0].reshape(-1, 3), 0.002,
                LINK_RGBA)]))
            vals, scale = self.chord_values()
            colours = None
            if vals is not None:
                colours = np.repeat(scale.rgba(vals), 2, axis=0)     # both ends of a chord
            chords = self._entity(ns, 'chords', lines=[_line(
                LINE_LIST, mod_a[:, 1].reshape(-1, 3), mod_b[:, 1].reshape(-1, 3), 0.003,
                (0.7, 0.7, 0.7, 1.0), colours)])
            chords['metadata'] = [{'key': 'colour_by', 'value': self.colour_by},
                                  {'key': 'scale', 'value': scale.label},
                                  {'key': 'scale_min', 'value': repr(scale.lo)},
                                  {'key': 'scale_max', 'value': repr(scale.hi)},
                                  {'key': 'blue_is', 'value': 'rigid' if scale.reverse
                                   else 'cold'}]
            ents.append(chords)
            ents.append(self._entity(ns, 'plates', lines=[_line(
                LINE_LIST, p0[n6:], p1[n6:], 0.0015, PLATE_RGBA)]))
        if self.trail:
            tip = self.trail[-1]
            ents.append(self._entity(ns, 'tip', spheres=[_shape(tip, (0.004,) * 3, TIP_RGBA)]))
            ents.append(self._entity(ns, 'trail', lines=[_line(
                LINE_STRIP, np.asarray(self.trail), None, 0.001, TRAIL_RGBA)]))
        if self.goal is not None:
            ents.append(self._entity(ns, 'goal', spheres=[_shape(self.goal, (0.006,) * 3,
                                                                  GOAL_RGBA)]))
        # always sent (no cubes: none): an entity lives until one of its id replaces it, so
        # leaving it out would keep the boxes of an earlier scene drawn
        cubes = []
        if self.obstacles_mm.shape[0]:
            for c, size, yaw in zip(*box_poses(self.obstacles_mm)):
                # a wall (0 thick) is drawn 0.5 mm thick, so that it shows from every side
                shown = [0.0005 if v == 0.0 else max(v * MM, 1e-4) for v in size]
                cube = _shape(c * MM, shown, OBSTACLE_RGBA)
                cube['pose']['orientation'] = {'x': 0.0, 'y': 0.0, 'z': float(np.sin(0.5 * yaw)),
                                               'w': float(np.cos(0.5 * yaw))}
                cubes.append(cube)
        ents.append(self._entity(ns, 'obstacles', cubes=cubes))
        return {'deletions': [], 'entities': ents}

    def frame_transforms(self, ns: int) -> list[dict]:
        """``frame_id`` -> ``plate_0..plate_N`` and ``tip`` transforms.

        Args:
            ns: time stamp, ns since the epoch.

        Returns:
            A list of ``FrameTransform`` dicts (``timestamp``, ``parent_frame_id``,
            ``child_frame_id``, ``translation``, ``rotation``); empty before the first plate
            poses.
        """
        if self.plate_poses is None:
            return []
        out = []
        frames = [(f'plate_{i}', T) for i, T in enumerate(self.plate_poses)]
        if self.trail:
            T = self.plate_poses[-1].copy()
            T[:3, 3] = self.trail[-1]
            frames.append(('tip', T))
        for child, T in frames:
            x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
            out.append({'timestamp': stamp(ns), 'parent_frame_id': self.frame_id,
                        'child_frame_id': child, 'translation': _xyz(T[:3, 3]),
                        'rotation': {'x': float(x), 'y': float(y), 'z': float(z),
                                     'w': float(w)}})
        return out


def tip_goal_distance(tip: Sequence[float], goal: Sequence[float] | None) -> dict:
    """The ``tip_goal`` plot channel.

    Args:
        tip: tip position (3,), m.
        goal: goal position (3,), m, or None.

    Returns:
        ``{'distance_mm': float | None, 'tip_mm': {x, y, z}, 'goal_mm': {x, y, z} | None}``.
    """
    t = np.asarray(tip, float).reshape(3)
    out: dict[str, Any] = {'tip_mm': _xyz(t / MM), 'distance_mm': None, 'goal_mm': None}
    if goal is not None:
        g = np.asarray(goal, float).reshape(3)
        out['distance_mm'] = float(np.linalg.norm(t - g) / MM)
        out['goal_mm'] = _xyz(g / MM)
    return out


def tendon_state(names: Sequence[str], position: Sequence[float],
                 effort: Sequence[float]) -> dict:
    """The ``tendons`` plot channel from a ``sensor_msgs/JointState``.

    Args:
        names: joint names (``tendon_1..3`` are used).
        position: positions (tendons: achieved displacement, m).
        effort: efforts (tendons: tension, model units).

    Returns:
        ``{'displacement_mm': [3], 'tension': [3]}`` (NaN-free: a missing tendon is 0).
    """
    idx = {n: i for i, n in enumerate(names)}
    d, f = [], []
    for k in (1, 2, 3):
        i = idx.get(f'tendon_{k}')
        ok = i is not None and i < len(position) and i < len(effort)
        dv = float(position[i]) / MM if ok else 0.0
        fv = float(effort[i]) if ok else 0.0
        d.append(dv if math.isfinite(dv) else 0.0)
        f.append(fv if math.isfinite(fv) else 0.0)
    return {'displacement_mm': d, 'tension': f}


def vsj_state(stiffness: Sequence[float] | None, temperature: Sequence[float] | None) -> dict:
    """The ``vsj`` plot channel.

    Args:
        stiffness: (3N,) VSJ stiffness or None.
        temperature: (3N,) VSJ temperatures, degC, or None.

    Returns:
        ``{'stiffness': [3N], 'temperature_c': [3N]}`` (empty lists for unknown values).
    """
    return {'stiffness': [] if stiffness is None else [float(v) for v in stiffness],
            'temperature_c': [] if temperature is None else [float(v) for v in temperature]}
