"""Scenes (docs/spec/tasks.md "Any scene").

Box collision, the scene file, walls as boxes, the generator and the /scene marker numbers.

Independent references: the exact segment-box distance by scipy's bounded least squares in the
box's frame (rotation built by scipy), points sampled densely along every link and plate edge
with a point-box distance of their own, and the original rectangle algorithm for the walls.
"""
import math

import numpy as np
import pytest
from scipy.optimize import lsq_linear
from scipy.spatial.transform import Rotation

from origami_ros.envs.collision import (
    Box,
    Rectangle,
    arm_segments,
    box_arrays,
    box_world_bounds,
    in_collision,
    min_distance,
    segment_box_distance,
    segment_box_distance_numpy,
    segment_rectangle_distance,
)
from origami_ros.envs.scene import (
    GENERATOR,
    Scene,
    SceneError,
    generate_scene,
    load_scene,
    save_scene,
    scene_from_cubes,
    scene_from_mapping,
    scene_to_cubes,
    start_collision,
    task_scene,
)
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel

TURNED = Box(center=(-45.0, 12.0, 60.0), size=(14.0, 30.0, 40.0), yaw_deg=30.0)


def ref_segment_box(p0, p1, box):
    """Exact distance: min |p0 + s (p1 - p0) - (c + R q)| over s in [0, 1], q in the box."""
    R = Rotation.from_euler('z', box.yaw_deg, degrees=True).as_matrix()
    h = 0.5 * np.asarray(box.size)
    free = h > 0                                     # a 0-thick axis is fixed at 0
    A = np.column_stack([np.subtract(p1, p0), -R[:, free]])
    b = np.asarray(box.center) - p0
    lb = np.concatenate([[0.0], -h[free]])
    ub = np.concatenate([[1.0], h[free]])
    res = lsq_linear(A, b, bounds=(lb, ub), method='bvls', tol=1e-14)
    return float(np.linalg.norm(A @ res.x - b))


def ref_point_box(pts, box):
    """Point-box distance of its own: rotate into the box (scipy), clamp, measure."""
    R = Rotation.from_euler('z', box.yaw_deg, degrees=True).as_matrix()
    q = (np.asarray(pts) - box.center) @ R        # rows: R^T (p - c)
    h = 0.5 * np.asarray(box.size)
    return np.linalg.norm(q - np.clip(q, -h, h), axis=-1)


@pytest.fixture(scope='module')
def arms():
    """Plate poses of 300 random arms (random designs and tendon commands)."""
    model = ForwardModel(n_modules=5)
    rng = np.random.default_rng(7)
    S = rng.uniform(0.4, 2.5, (300, model.n_stiffness))
    D = rng.uniform(0.0, 170.0, (300, 3))
    eq = model.solve_batch(D, S)
    return np.asarray(eq.plate_poses)[np.asarray(eq.converged)]


def test_segment_box_distance_against_least_squares():
    rng = np.random.default_rng(0)
    boxes = [TURNED, Box((0.0, 0.0, 0.0), (4.0, 6.0, 2.0)), Box((1.0, 2.0, 3.0), (0.0, 6.0, 2.0),
                                                                 yaw_deg=-75.0)]
    for box in boxes:
        c = np.asarray(box.center)
        p0 = c + rng.normal(0, 25, (150, 3))
        p1 = p0 + rng.normal(0, 20, (150, 3))
        p1[:10] = p0[:10]                              # zero length
        p1[10:20, 2] = p0[10:20, 2]                    # horizontal
        d = segment_box_distance(p0, p1, box.as_array())
        ref = np.array([ref_segment_box(a, b, box) for a, b in zip(p0, p1)])
        np.testing.assert_allclose(d, ref, atol=1e-9)
        np.testing.assert_allclose(segment_box_distance_numpy(p0, p1, box.as_array()), ref,
                                   atol=1e-9)
        lo, hi = box_world_bounds([box])                 # the world bounds hold every corner
        corners = np.asarray(box.center) + (Rotation.from_euler('z', box.yaw_deg, degrees=True)
                                            .apply(np.array(np.meshgrid(*[[-.5, .5]] * 3))
                                                   .reshape(3, -1).T * box.size))
        assert np.all(corners >= lo - 1e-12) and np.all(corners <= hi + 1e-12)
        np.testing.assert_allclose(np.r_[corners.min(0), corners.max(0)], np.r_[lo[0], hi[0]],
                                   atol=1e-6)
    # through the middle of the turned box, and along its face just outside
    assert segment_box_distance(TURNED.center + np.array([-50, 0, 0]),
                                TURNED.center + np.array([50, 0, 0]), TURNED.as_array()) == 0.0
    R = Rotation.from_euler('z', 30, degrees=True).as_matrix()
    off = np.asarray(TURNED.center) + R @ [7.0 + 1.0 + 1e-6, 0.0, 0.0]
    d = segment_box_distance(off - R @ [0, 40, 0], off + R @ [0, 40, 0], TURNED.as_array())
    assert d == pytest.approx(1.0 + 1e-6, abs=1e-9)


def test_arm_against_boxes_by_sampled_points(arms):
    """Links and plate edges sampled every < 0.3 mm against the exact distance.

    The exact minimum lies at most half a sample gap below the sampled one and never above it;
    collision answers agree outside that band. One box turned, one thick and unturned, one a
    wall.
    """
    boxes = [TURNED, Box((-30.0, -10.0, 120.0), (20.0, 25.0, 30.0)),
             Box((-25.0, 0.0, 25.0), (0.0, 60.0, 50.0))]
    scene = Scene(tuple(boxes))
    p0, p1 = arm_segments(arms)
    n = 160
    s = np.linspace(0.0, 1.0, n)
    pts = p0[..., None, :] + s[:, None] * (p1 - p0)[..., None, :]       # (B, M, n, 3)
    gap = 0.5 * np.linalg.norm(p1 - p0, axis=-1).max() / (n - 1)
    assert gap < 0.15
    sampled = np.min([ref_point_box(pts, b).min(axis=(-2, -1)) for b in boxes], axis=0)
    exact = min_distance(arms, scene)
    assert np.all(exact <= sampled + 1e-9)
    assert np.all(sampled - exact <= gap + 1e-9)
    hit = in_collision(arms, scene)
    assert np.all(hit[sampled < 1.0])                      # a sampled point inside: collides
    assert not np.any(hit[exact >= 1.0])
    assert not np.all(hit) and np.any(hit)                 # both answers occur in the sample
    assert np.any(hit & (min_distance(arms, Scene((TURNED,))) < 1.0))   # the turned box counts


def test_task_walls_as_boxes_give_the_same_collisions(arms):
    """The walls written as boxes (the spec's file form) against the rectangle algorithm.

    On the random arms and on arms bent towards the walls.
    """
    model = ForwardModel(n_modules=5)
    rng = np.random.default_rng(3)
    S = rng.uniform(0.4, 2.5, (200, model.n_stiffness))
    D = np.column_stack([rng.uniform(40, 170, 200), rng.uniform(0, 60, (200, 2))])
    eq = model.solve_batch(D, S)
    poses = np.concatenate([arms, np.asarray(eq.plate_poses)[np.asarray(eq.converged)]])
    p0, p1 = arm_segments(poses)
    for task in ('one_obstacle', 'two_obstacles'):
        spec = load_task(task)
        written = scene_from_mapping({'obstacles': [
            {'center': [r.x0, 0.5 * (r.y_lo + r.y_hi), 0.5 * (r.z_lo + r.z_hi)],
             'size': [0.0, r.y_hi - r.y_lo, r.z_hi - r.z_lo]} for r in spec.obstacles]})
        assert written == task_scene(task)
        ref = np.min([segment_rectangle_distance(p0, p1, r).min(axis=-1)
                      for r in spec.obstacles], axis=0)
        np.testing.assert_allclose(min_distance(poses, written), ref, atol=1e-9)
        hit_ref = ref < 1.0
        np.testing.assert_array_equal(in_collision(poses, written), hit_ref)
        np.testing.assert_array_equal(in_collision(poses, spec.obstacles), hit_ref)
        assert 0 < hit_ref.sum() < len(poses)


def test_three_box_scene_and_start_check():
    scene, goal = generate_scene(5, 0, n_boxes=3)
    assert len(scene) == 3
    model = ForwardModel(n_modules=5)
    rng = np.random.default_rng(1)
    eq = model.solve_batch(rng.uniform(0, 170, (200, 3)),
                           rng.uniform(0.4, 2.5, (200, model.n_stiffness)))
    poses = np.asarray(eq.plate_poses)
    each = np.array([in_collision(poses, [b]) for b in scene.boxes])
    np.testing.assert_array_equal(in_collision(poses, scene), each.any(axis=0))
    # the straight arm starts clear of every generated box; a box on the arm is refused
    straight = np.asarray(model.solve(np.zeros(3), np.ones(model.n_stiffness)).plate_poses)
    assert start_collision(scene, straight) is None
    bad = Scene(scene.boxes + (Box((0.0, 0.0, 100.0), (60.0, 60.0, 4.0), yaw_deg=10.0),))
    reason = start_collision(bad, straight)
    assert reason is not None and 'box 3' in reason and 'collides' in reason


def test_generator_is_seeded_and_places_boxes_as_documented():
    g = GENERATOR['goal_region']
    lo, hi = np.array([g[a][0] for a in 'xyz']), np.array([g[a][1] for a in 'xyz'])
    sizes = set()
    for i in range(30):
        a, ga = generate_scene(11, i)
        b, gb = generate_scene(11, i)
        assert a == b and np.array_equal(ga, gb)
        assert np.all((ga >= lo) & (ga <= hi)) and 1 <= len(a) <= 3
        sizes.add(len(a))
        blocker = a.boxes[0]
        # the blocker crosses the straight line from the base to the goal
        assert segment_box_distance(np.zeros(3), ga, blocker.as_array()) == 0.0
        assert blocker.center[2] - 0.5 * blocker.size[2] == pytest.approx(0.0, abs=1e-6)
        assert blocker.size[2] <= max(ga[2], 1e-9) + GENERATOR['blocker']['over_line_mm'] + 1e-6
        for bx in a.boxes:
            assert ref_point_box(ga[None], bx)[0] >= GENERATOR['goal_margin_mm'] - 1e-9
    assert sizes == {1, 2, 3}
    assert generate_scene(12, 0)[0] != generate_scene(11, 0)[0]


def test_scene_file_round_trip_and_errors(tmp_path):
    scene = Scene((TURNED, Box((-25.0, 0.0, 25.0), (0.0, 60.0, 50.0))))
    p = save_scene(scene, tmp_path / 'a.yaml')
    assert load_scene(p) == scene
    assert list(tmp_path.iterdir()) == [p]                 # no temporary file left
    assert len(load_scene(_write(tmp_path, 'frame: base_link\nobstacles: []\n'))) == 0
    bad = {
        'obstacles:\n  - {center: [1, 2], size: [1, 1, 1]}\n': 'obstacles[0].center',
        'obstacles:\n  - {center: [1, 2, 3], size: [1, -1, 1]}\n': 'obstacles[0].size',
        'obstacles:\n  - {center: [1, 2, 3], size: [1, 1, 1], yaw: 3}\n': "['yaw']",
        'obstacles:\n  - {center: [1, 2, .nan], size: [1, 1, 1]}\n': 'finite',
        'obstacles:\n  - {center: [1, 2, 3], size: [1, 1, 1], yaw_deg: x}\n': 'yaw_deg',
        'obstacles:\n  - {size: [1, 1, 1]}\n': 'missing "center"',
        'frame: world\nobstacles: []\n': 'frame',
        'obstacle: []\n': 'unknown key',
        'obstacles: [[': 'not valid YAML',
        'obstacles:\n  - {center: [0.1, 0.2, 50000], size: [1, 1, 1]}\n': 'not m',
    }
    for text, words in bad.items():
        f = _write(tmp_path, text)
        with pytest.raises(SceneError) as e:
            load_scene(f)
        assert words in str(e.value) and str(f) in str(e.value), (text, str(e.value))
    with pytest.raises(SceneError, match='cannot read'):
        load_scene(tmp_path / 'missing.yaml')


def _write(tmp_path, text):
    f = tmp_path / f'bad{len(list(tmp_path.iterdir()))}.yaml'
    f.write_text(text)
    return f


def test_cubes_round_trip_and_refusals():
    scene = Scene((TURNED, Box((-25.0, 0.0, 25.0), (0.0, 60.0, 50.0))))
    cubes = scene_to_cubes(scene)
    back = scene_from_cubes(cubes)
    for a, b in zip(back.boxes, scene.boxes):
        np.testing.assert_allclose(a.center, b.center, atol=1e-9)
        np.testing.assert_allclose(a.size, b.size, atol=1e-9)
        assert a.yaw_deg == pytest.approx(b.yaw_deg, abs=1e-9)
    np.testing.assert_allclose(box_arrays(back), box_arrays(scene), atol=1e-9)
    q = Rotation.from_euler('x', 10, degrees=True).as_quat()
    tilted = dict(cubes[0], orientation=tuple(q))
    with pytest.raises(SceneError, match='only turn about the z axis'):
        scene_from_cubes([tilted])
    with pytest.raises(SceneError, match='frame_id'):
        scene_from_cubes([dict(cubes[0], frame_id='map')])
    with pytest.raises(SceneError, match='CUBE'):
        scene_from_cubes([dict(cubes[0], type='SPHERE')])
    with pytest.raises(SceneError, match='finite'):
        scene_from_cubes([dict(cubes[0], scale=(math.nan, 1.0, 1.0))])
    assert scene_from_cubes([dict(cubes[1], orientation=(0, 0, 0, 0))]).boxes[0].yaw_deg == 0.0


def test_rectangle_inputs_still_work():
    r = Rectangle(-25.0, -30.0, 30.0, 0.0, 50.0)
    np.testing.assert_array_equal(box_arrays([r]), box_arrays(np.array([[-25, -30, 30, 0, 50.]])))
    assert box_arrays(None).shape == (0, 11)
    with pytest.raises(ValueError, match='5 / 11 numbers'):
        box_arrays([[1.0, 2.0]])
