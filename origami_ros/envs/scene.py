"""Scenes: obstacles given at run time, as boxes (pure logic, no rclpy).

Reference: ``docs/spec/tasks.md``, "Any scene"; user documentation: ``docs/scenes.md``.

A scene file (YAML, mm and degrees)::

    frame: base_link
    obstacles:
      - {center: [-25.0, 0.0, 25.0], size: [0.0, 60.0, 50.0]}             # one_obstacle's wall
      - {center: [-55.0, 15.0, 150.0], size: [10.0, 20.0, 40.0], yaw_deg: 30.0}

A box is its centre, its full edge lengths along its own x, y, z (>= 0; a wall is a box 0
thick) and an optional turn ``yaw_deg`` about the world z axis. The arm collides when a link or
plate comes closer than the 1 mm clearance to a box (:mod:`origami_ros.envs.collision`, which
takes a :class:`Scene` wherever it takes obstacles).

* :func:`load_scene` / :func:`scene_from_mapping` read and validate a scene (a ``SceneError``
  names the file, the entry and the key that is wrong); :func:`save_scene` writes one
  atomically.
* :func:`task_scene` gives a task's walls as a scene (same collisions as the rectangles).
* :func:`generate_scene` draws a seeded scene and goal (``docs/scenes.md``, "Generated scenes").
* :func:`scene_to_cubes` / :func:`scene_from_cubes`: the plain numbers of the ``/scene``
  ``CUBE`` markers (m, quaternions), for the ROS glue.
* :func:`start_collision` says whether (and with which box) an arm pose already collides.
"""
from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml

from origami_ros.files import write_text

from .collision import Box, arm_obstacle_distance, box_arrays, point_box_distance
from .tasks import GoalRegion, TaskSpec, load_task

if TYPE_CHECKING:
    from collections.abc import Iterable

    from numpy.typing import ArrayLike

    from .collision import ArmGeometry

__all__ = ['SceneError', 'Scene', 'scene_from_mapping', 'load_scene', 'save_scene',
           'scene_to_mapping', 'task_scene', 'generate_scene', 'generated_scenes',
           'scene_to_cubes', 'scene_from_cubes', 'start_collision', 'FRAME', 'GENERATOR']

FRAME = 'base_link'
_BOX_KEYS = {'center', 'size', 'yaw_deg'}
MAX_BOXES = 256
MAX_EXTENT_MM = 10000.0   # 10 m: larger numbers are taken for a unit mistake (m vs mm)


class SceneError(ValueError):
    """A scene that cannot be used; the message names the source, the entry and the key."""


@dataclass(frozen=True)
class Scene:
    """Boxes around the arm, in the ``base_link`` frame (mm, degrees).

    Attributes:
        boxes: the obstacles.
        source: where the scene came from (a file name, ``task:<name>``, ``generated:...``,
            ``/scene``), for messages.
    """

    boxes: tuple = ()
    source: str = field(default='', compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, 'boxes', tuple(self.boxes))
        for i, b in enumerate(self.boxes):
            if not isinstance(b, Box):
                raise SceneError(f'scene {self.source or "?"}: obstacles[{i}] is not a Box: {b!r}')

    def __len__(self) -> int:
        return len(self.boxes)

    def __iter__(self) -> Iterator[Box]:
        return iter(self.boxes)

    def arrays(self) -> np.ndarray:
        """The boxes as (K, BOX_COLS) rows (:func:`origami_ros.envs.collision.box_arrays`)."""
        return box_arrays(self.boxes)

    def describe(self, i: int) -> str:
        """``box i (centre [..], size [..], yaw ..)`` for messages."""
        b = self.boxes[i]
        yaw = f', yaw {b.yaw_deg:g} deg' if b.yaw_deg else ''
        return (f'box {i} (centre [{", ".join(f"{v:g}" for v in b.center)}] mm, size '
                f'[{", ".join(f"{v:g}" for v in b.size)}] mm{yaw})')


# --------------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------------

def _numbers(v: object, n: int, what: str):
    if isinstance(v, (str, bytes)) or not isinstance(v, Sequence) or len(v) != n:
        raise SceneError(f'{what}: expected a list of {n} numbers (mm), got {v!r}')
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise SceneError(f'{what}: expected numbers, got {x!r}')
        x = float(x)
        if not math.isfinite(x):
            raise SceneError(f'{what}: expected finite numbers, got {x!r}')
        if abs(x) > MAX_EXTENT_MM:
            raise SceneError(f'{what}: {x:g} mm is beyond {MAX_EXTENT_MM:g} mm '
                             '(scene files are in mm, not m)')
        out.append(x)
    return tuple(out)


def scene_from_mapping(m: Mapping, source: str = '<mapping>') -> Scene:
    """A scene from a parsed scene file (see the module docstring).

    Args:
        m: mapping with ``obstacles`` (a list of ``{center, size[, yaw_deg]}``) and an optional
            ``frame`` (only ``base_link``).
        source: name used in messages.

    Raises:
        SceneError: anything missing, unknown, non-finite, negative or of the wrong shape,
            naming the source, entry and key.
    """
    where = f'scene {source}'
    if m is None:
        raise SceneError(f'{where}: empty; expected a mapping with "obstacles"')
    if not isinstance(m, Mapping):
        raise SceneError(f'{where}: expected a mapping with "obstacles", got {type(m).__name__}')
    unknown = set(m) - {'frame', 'obstacles'}
    if unknown:
        raise SceneError(f'{where}: unknown key(s) {sorted(map(str, unknown))}; a scene has '
                         '"frame" and "obstacles"')
    frame = m.get('frame', FRAME)
    if frame != FRAME:
        raise SceneError(f'{where}: frame must be {FRAME!r} (the arm\'s base), got {frame!r}')
    if 'obstacles' not in m:
        raise SceneError(f'{where}: missing "obstacles" (a list, [] for none)')
    obs = m['obstacles'] if m['obstacles'] is not None else []
    if isinstance(obs, (str, bytes, Mapping)) or not isinstance(obs, Sequence):
        raise SceneError(f'{where}: "obstacles" must be a list of boxes, got {obs!r}')
    if len(obs) > MAX_BOXES:
        raise SceneError(f'{where}: {len(obs)} obstacles, at most {MAX_BOXES}')
    boxes = []
    for i, o in enumerate(obs):
        w = f'{where}: obstacles[{i}]'
        if not isinstance(o, Mapping):
            raise SceneError(f'{w}: expected {{center: [x, y, z], size: [sx, sy, sz], '
                             f'yaw_deg: a}}, got {o!r}')
        unknown = set(o) - _BOX_KEYS
        if unknown:
            raise SceneError(f'{w}: unknown key(s) {sorted(map(str, unknown))}; a box has '
                             'center, size and yaw_deg')
        for k in ('center', 'size'):
            if k not in o:
                raise SceneError(f'{w}: missing "{k}" (3 numbers, mm)')
        c = _numbers(o['center'], 3, f'{w}.center')
        s = _numbers(o['size'], 3, f'{w}.size')
        if min(s) < 0.0:
            raise SceneError(f'{w}.size: edge lengths must be >= 0 mm (0 for a wall), got '
                             f'{list(s)}')
        yaw = o.get('yaw_deg', 0.0)
        if isinstance(yaw, bool) or not isinstance(yaw, (int, float)) \
                or not math.isfinite(float(yaw)):
            raise SceneError(f'{w}.yaw_deg: expected a finite number of degrees, got {yaw!r}')
        boxes.append(Box(center=c, size=s, yaw_deg=float(yaw)))
    return Scene(tuple(boxes), source=source)


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file.

    Raises:
        SceneError: the file is missing, is not YAML, or is not a valid scene (the message
            names the file and what is wrong).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise SceneError(f'scene {p}: cannot read: {e.strerror or e}') from e
    try:
        m = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise SceneError(f'scene {p}: not valid YAML: {e}') from e
    return scene_from_mapping(m, source=str(p))


def scene_to_mapping(scene: Scene) -> dict:
    """The scene as the mapping a scene file holds (``yaw_deg`` only where not 0)."""
    obs = []
    for b in scene.boxes:
        o = {'center': [float(v) for v in b.center], 'size': [float(v) for v in b.size]}
        if b.yaw_deg:
            o['yaw_deg'] = float(b.yaw_deg)
        obs.append(o)
    return {'frame': FRAME, 'obstacles': obs}


def save_scene(scene: Scene, path: str | Path) -> Path:
    """Write a scene file atomically (temporary file in the same folder, then rename)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    m = scene_to_mapping(scene)
    lines = ['# scene (mm, degrees): docs/spec/tasks.md "Any scene"', f'frame: {FRAME}',
             'obstacles:' + (' []' if not m['obstacles'] else '')]
    for o in m['obstacles']:
        items = [f'center: [{", ".join(repr(v) for v in o["center"])}]',
                 f'size: [{", ".join(repr(v) for v in o["size"])}]']
        if 'yaw_deg' in o:
            items.append(f'yaw_deg: {o["yaw_deg"]!r}')
        lines.append('  - {' + ', '.join(items) + '}')
    write_text(p, '\n'.join(lines) + '\n')
    return p


def task_scene(task: str | TaskSpec) -> Scene:
    """A task's walls (``config/tasks.yaml`` rectangles) as a scene of boxes 0 thick in x.

    Args:
        task: a task name or a ``TaskSpec``.
    """
    spec = task if isinstance(task, TaskSpec) else load_task(task)
    boxes = []
    for o in spec.obstacles:
        boxes.append(o if isinstance(o, Box) else Box.from_rectangle(o))
    return Scene(tuple(boxes), source=f'task:{spec.name}')


# --------------------------------------------------------------------------------------------
# the arm against a scene
# --------------------------------------------------------------------------------------------

def start_collision(scene: Scene, plate_poses: ArrayLike, clearance: float = 1.0,
                    geometry: ArmGeometry | None = None) -> str | None:
    """Why the arm at ``plate_poses`` (N+1, 4, 4) cannot start in ``scene``, or None.

    Returns:
        None when every link and plate keeps at least ``clearance`` (mm) from every box, else
        a sentence naming the closest offending box and its distance.
    """
    if not len(scene):
        return None
    d = arm_obstacle_distance(np.asarray(plate_poses, dtype=float), scene, geometry)  # (M, K)
    per_box = d.min(axis=0)
    k = int(np.argmin(per_box))
    if per_box[k] >= clearance:
        return None
    return (f'the arm already collides with {scene.describe(k)}: a link or plate is '
            f'{per_box[k]:.2f} mm from it, closer than the {clearance:g} mm clearance')


# --------------------------------------------------------------------------------------------
# ROS markers as plain numbers
# --------------------------------------------------------------------------------------------

def scene_to_cubes(scene: Scene) -> list[dict]:
    """The ``/scene`` CUBE markers' numbers, one dict per box in order (ids 0..K-1).

    Each: ``{'id', 'position' (3, m), 'orientation' (x, y, z, w), 'scale' (3, m)}``. Sizes are
    the boxes' own (0 for a wall), so a subscriber plans around exactly what was published.
    """
    out = []
    for i, b in enumerate(scene.boxes):
        h = 0.5 * math.radians(b.yaw_deg)
        out.append({'id': i, 'position': tuple(v * 1e-3 for v in b.center),
                    'orientation': (0.0, 0.0, math.sin(h), math.cos(h)),
                    'scale': tuple(v * 1e-3 for v in b.size)})
    return out


def scene_from_cubes(cubes: Iterable[Mapping], source: str = '/scene', tol: float = 1e-6) -> Scene:
    """A scene from CUBE markers' numbers (as :func:`scene_to_cubes` gives them).

    Each entry: ``position`` (3, m), ``orientation`` (x, y, z, w), ``scale`` (3, m); optional
    ``frame_id`` (empty or ``base_link``), ``type`` (must be ``'CUBE'`` when given) and ``ns``/
    ``id`` for messages.

    Raises:
        SceneError: a marker that is not a cube, in another frame, non-finite, negative in
            size, or turned about anything but the world z axis (the spec's boxes turn about
            z only).
    """
    boxes = []
    for i, c in enumerate(cubes):
        w = f'scene {source}: marker {i}' + (f' (ns {c.get("ns")!r}, id {c.get("id")})'
                                             if 'ns' in c or 'id' in c else '')
        if c.get('type', 'CUBE') != 'CUBE':
            raise SceneError(f'{w}: only CUBE markers are boxes, got type {c.get("type")!r}')
        frame = c.get('frame_id', FRAME) or FRAME
        if frame.lstrip('/') != FRAME:
            raise SceneError(f'{w}: frame_id must be {FRAME!r}, got {frame!r}')
        pos = np.asarray(c['position'], dtype=float)
        scale = np.asarray(c['scale'], dtype=float)
        q = np.asarray(c['orientation'], dtype=float)
        if pos.shape != (3,) or scale.shape != (3,) or q.shape != (4,) \
                or not (np.all(np.isfinite(pos)) and np.all(np.isfinite(scale))
                        and np.all(np.isfinite(q))):
            raise SceneError(f'{w}: position, scale (3 each) and orientation (4) must be '
                             'finite numbers')
        if np.any(scale < 0.0):
            raise SceneError(f'{w}: scale must be >= 0, got {scale.tolist()}')
        if np.any(np.abs(pos) * 1e3 > MAX_EXTENT_MM) or np.any(scale * 1e3 > MAX_EXTENT_MM):
            raise SceneError(f'{w}: beyond {MAX_EXTENT_MM * 1e-3:g} m (markers are in m)')
        n = float(np.linalg.norm(q))
        if n < 1e-9:
            q = np.array([0.0, 0.0, 0.0, 1.0])     # an unset quaternion (all 0): no turn
        else:
            q = q / n
        if abs(q[0]) > tol or abs(q[1]) > tol:
            raise SceneError(f'{w}: a box may only turn about the z axis, got the quaternion '
                             f'{q.round(6).tolist()} (x, y, z, w)')
        yaw = math.degrees(2.0 * math.atan2(q[2], q[3]))
        yaw = (yaw + 180.0) % 360.0 - 180.0
        if abs(yaw) < 1e-9:
            yaw = 0.0
        boxes.append(Box(center=tuple(pos * 1e3), size=tuple(scale * 1e3), yaw_deg=yaw))
    return Scene(tuple(boxes), source=source)


# --------------------------------------------------------------------------------------------
# generated scenes (docs/scenes.md, "Generated scenes")
# --------------------------------------------------------------------------------------------

# Every number of the generator, so that a scene can be drawn again from (seed, index) alone.
GENERATOR = {
    'version': 1,
    'arm_margin_mm': 2.0,         # kept beyond the collision clearance from the straight arm
    'goal_margin_mm': 8.0,        # no box comes closer than this to the goal point
    'tries': 200,                 # redraws of one box before it is left out
    # goals: the tasks' region with x <= -40 mm, so that a blocker fits between arm and goal
    'goal_region': {'x': (-70.0, -40.0), 'y': (-20.0, 20.0), 'z': (30.0, 70.0)},
    'blocker': {'thickness': (0.0, 10.0), 'width': (30.0, 70.0), 'radial_gap': (0.0, 10.0),
                'yaw_jitter_deg': (-20.0, 20.0), 'over_line_mm': 5.0},
    'overhead': {'thickness': (0.0, 10.0), 'width': (40.0, 70.0), 'beyond_goal': (5.0, 25.0),
                 'bottom': (120.0, 150.0), 'height': (30.0, 65.0),
                 'yaw_jitter_deg': (-20.0, 20.0)},
    'side': {'radial': (-10.0, 10.0), 'lateral_gap': (30.0, 45.0), 'depth': (10.0, 25.0),
             'width': (10.0, 25.0), 'top_over_goal': (0.0, 40.0), 'yaw_jitter_deg': (-30.0, 30.0)},
}


def _straight_arm_poses(n_modules: int = 5):
    from origami_ros.model import ForwardModel  # noqa: PLC0415 - heavy; only the generator

    m = ForwardModel(n_modules=n_modules)
    S = np.full(m.n_stiffness, 1.0)
    return np.asarray(m.solve(np.zeros(3), S).plate_poses)


def _box_about(rng: np.random.Generator, kind: str, goal: np.ndarray, rho_g: float, phi: float,
               cfg: Mapping):
    """One candidate box of ``kind`` for a goal at radius rho_g and azimuth phi."""
    u = lambda r: float(rng.uniform(*r))  # noqa: E731
    c = cfg[kind]
    er = np.array([math.cos(phi), math.sin(phi), 0.0])      # radial, towards the goal
    et = np.array([-math.sin(phi), math.cos(phi), 0.0])     # lateral
    if kind == 'blocker':
        t, w = u(c['thickness']), u(c['width'])
        near = 26.0 + 0.5 * t                                   # clear of the straight arm
        far = max(near, rho_g - cfg['goal_margin_mm'] - 0.5 * t)  # clear of the goal
        rho = min(near + u(c['radial_gap']), far)
        z_line = goal[2] * rho / rho_g
        top_lo = z_line + c['over_line_mm']
        top = float(rng.uniform(top_lo, max(top_lo, goal[2])))
        centre = rho * er + np.array([0.0, 0.0, 0.5 * top])
        size = (t, w, top)
    elif kind == 'overhead':
        t, w = u(c['thickness']), u(c['width'])
        rho = rho_g + u(c['beyond_goal'])
        bottom, height = u(c['bottom']), u(c['height'])
        centre = rho * er + np.array([0.0, 0.0, bottom + 0.5 * height])
        size = (t, w, height)
    else:
        depth, w = u(c['depth']), u(c['width'])
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        top = goal[2] + u(c['top_over_goal'])
        lat = side * (u(c['lateral_gap']) + 0.5 * w)
        centre = (rho_g + u(c['radial'])) * er + lat * et + np.array([0.0, 0.0, 0.5 * top])
        size = (depth, w, top)
    yaw = math.degrees(phi) + u(c['yaw_jitter_deg'])
    yaw = round((yaw + 180.0) % 360.0 - 180.0, 6)
    return Box(center=tuple(float(round(v, 6)) for v in centre),
               size=tuple(float(round(v, 6)) for v in size), yaw_deg=yaw)


def generate_scene(seed: int, index: int = 0, region: GoalRegion | None = None,
                   n_boxes: int | None = None,
                   arm_poses: ArrayLike | None = None, clearance: float = 1.0) -> tuple[Scene,
                   np.ndarray]:
    """A seeded scene of 1-3 boxes between the arm's base and a goal, and that goal.

    The same ``(seed, index)`` always gives the same scene and goal (numpy's
    ``default_rng([seed, index])``; the numbers are in :data:`GENERATOR`, the rules in
    ``docs/scenes.md``): the goal is uniform in ``region``; box 0 (a "blocker") stands on the
    base plane across the straight line from the base to the goal and is taller than that line
    where it crosses it (so the straight reach is blocked) but no taller than the goal; the
    others are an "overhead" box beyond the goal (like ``two_obstacles``' upper wall) or a
    "side" box beside it. A box that would come within ``arm_margin_mm`` beyond the clearance of
    the straight arm, or within ``goal_margin_mm`` of the goal, is drawn again.

    Args:
        seed: the scene family's seed (held-out evaluations use seeds no training used).
        index: the scene's number in the family.
        region: goal region (a ``GoalRegion``; default ``GENERATOR['goal_region']``: the
            tasks' region with x <= -40 mm).
        n_boxes: 1-3, or None to draw it (uniform).
        arm_poses: the straight arm's plate poses (default: the 5-module model at D = 0).
        clearance: the collision clearance, mm.

    Returns:
        ``(scene, goal)``: a :class:`Scene` (source ``generated:seed=S,index=I``) and the goal
        (3,) mm.
    """
    if n_boxes is not None and not (isinstance(n_boxes, (int, np.integer)) and 1 <= n_boxes <= 3):
        raise ValueError(f'n_boxes must be 1, 2 or 3 (or None to draw it), got {n_boxes!r}')
    cfg = GENERATOR
    if region is None:
        gr = cfg['goal_region']
        region = GoalRegion(lo=np.array([gr[a][0] for a in 'xyz']),
                            hi=np.array([gr[a][1] for a in 'xyz']))
    poses = _straight_arm_poses() if arm_poses is None else np.asarray(arm_poses, dtype=float)
    rng = np.random.default_rng([int(seed), int(index)])
    goal = rng.uniform(region.lo, region.hi)
    n = int(rng.integers(1, 4)) if n_boxes is None else int(n_boxes)
    kinds = ['blocker'] + [('overhead' if rng.uniform() < 0.5 else 'side') for _ in range(n - 1)]
    rho_g = max(float(math.hypot(goal[0], goal[1])), 1e-6)
    phi = math.atan2(goal[1], goal[0])
    boxes = []
    for kind in kinds:
        for _ in range(cfg['tries']):
            b = _box_about(rng, kind, goal, rho_g, phi, cfg)
            if point_box_distance(goal, b.as_array()) < cfg['goal_margin_mm']:
                continue
            d = arm_obstacle_distance(poses, [b]).min()
            if d < clearance + cfg['arm_margin_mm']:
                continue
            boxes.append(b)
            break
    return Scene(tuple(boxes), source=f'generated:seed={int(seed)},index={int(index)}'), goal


def generated_scenes(n: int, seed: int, region: GoalRegion | None = None,
                     arm_poses: ArrayLike | None = None) -> list[tuple[Scene, np.ndarray]]:
    """The first ``n`` scenes and goals of family ``seed``: [(scene, goal), ...]."""
    poses = _straight_arm_poses() if arm_poses is None else arm_poses
    return [generate_scene(seed, i, region=region, arm_poses=poses) for i in range(int(n))]
