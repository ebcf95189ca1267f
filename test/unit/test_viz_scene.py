"""The Foxglove scene (origami_ros.viz) against geometry and independent decoders, no ROS.

* Geometry: on the straight arm every link ends at the joint radius (spec: r = 17.8979 mm),
  all have one length (3-fold symmetry) and each spans its module; a chord's colour is its own
  VSJ's stiffness (only the one softened VSJ turns red, and its chord lies in that module);
  tip, trail, goal and obstacles are where they were put; the transforms re-compose the plate
  poses.
* Encodings: the SDK's protobuf bytes decode with ``google.protobuf`` from the schema the SDK
  advertises, and the ROS 2 ``foxglove_msgs`` CDR decodes with ``mcap_ros2`` from the generated
  schema text, both to the values of the scene.
* Offline replays (``origami-eval --mcap``): every step's scene shows the recorded tip (read back
  with ``rosbags``); an episode the model does not reproduce gets no scene, and says why.
"""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from origami_ros.envs.collision import Box, Rectangle
from origami_ros.envs.scene import Scene
from origami_ros.evaluation.offline_recording import write_offline_episode
from origami_ros.model import ForwardModel
from origami_ros.recording import read_metadata
from origami_ros.recording.msgdefs import message_definition, serialize
from origami_ros.viz import foxglove_msgs, sdk
from origami_ros.viz.scene import ArmScene, pose_matrix, tendon_state, tip_goal_distance

from ros_helpers import read_bag

N = 5
R_M = 17.8979e-3
MM = 1e-3


@pytest.fixture(scope='module')
def straight():
    fm = ForwardModel(n_modules=N)
    eq = fm.solve(np.zeros(3), np.full(3 * N, 2.5))
    T = np.asarray(eq.plate_poses, float).copy()
    T[:, :3, 3] *= MM
    return T, np.asarray(eq.tip_position, float) * MM


@pytest.fixture(scope='module')
def bent():
    fm = ForwardModel(n_modules=N)
    eq = fm.solve(np.array([25.0, 0.0, 0.0]), np.full(3 * N, 0.8))
    T = np.asarray(eq.plate_poses, float).copy()
    T[:, :3, 3] *= MM
    return T, np.asarray(eq.tip_position, float) * MM


def _scene(T, tip, **kw):
    sc = ArmScene(N, **kw)
    sc.set_plate_matrices(T)
    sc.add_tip(tip)
    return sc


def _entities(d):
    return {e['id']: e for e in d['entities']}


def _pts(line):
    return np.array([[p['x'], p['y'], p['z']] for p in line['points']])


def test_straight_arm_links_end_at_the_joint_radius_and_are_symmetric(straight):
    T, tip = straight
    ents = _entities(_scene(T, tip).scene_update(0))
    pts = _pts(ents['links']['lines'][0]).reshape(-1, 2, 3)
    assert pts.shape == (3 * N, 2, 3)
    np.testing.assert_allclose(np.linalg.norm(pts[..., :2], axis=-1), R_M, rtol=1e-9)
    length = np.linalg.norm(pts[:, 1] - pts[:, 0], axis=-1)
    np.testing.assert_allclose(length, length[0], rtol=1e-9)            # 3-fold symmetry
    z = T[:, 2, 3]
    for j in range(N):                                      # module j between plates j, j+1
        seg = pts[3 * j:3 * j + 3]
        assert np.all(seg[..., 2] > z[j]) and np.all(seg[..., 2] < z[j + 1])


def test_each_chord_takes_its_own_vsjs_colour(bent):
    T, tip = bent
    s = np.full(3 * N, 2.5)
    j, k = 3, 2                                             # module 4, face 3 (0-based)
    s[3 * j + k] = 0.4
    sc = _scene(T, tip)
    sc.set_stiffness(s)
    line = _entities(sc.scene_update(0))['chords']['lines'][0]
    cols = np.array([[c['r'], c['g'], c['b']] for c in line['colors']]).reshape(-1, 2, 3)
    red = np.where(cols[:, 0, 0] > 0.99)[0]
    assert red.tolist() == [3 * j + k]
    assert np.all(cols[np.arange(3 * N) != 3 * j + k, :, 2] > 0.99)           # the rest blue
    seg = _pts(line).reshape(-1, 2, 3)[3 * j + k]
    z = T[:, 2, 3]
    assert z[j] < seg[:, 2].min() and seg[:, 2].max() < z[j + 1]
    sc.colour_by = 'temperature'
    sc.set_temperature(np.full(3 * N, 25.0))
    line = _entities(sc.scene_update(0))['chords']['lines'][0]
    assert all(c['b'] > 0.99 for c in line['colors'])                         # cold: blue


def test_tip_trail_goal_obstacles_and_transforms(bent):
    T, tip = bent
    goal = np.array([0.05, 0.0, 0.15])
    sc = ArmScene(N, goal=goal, obstacles=[Rectangle(40.0, -10.0, 10.0, 20.0, 80.0)])
    sc.set_plate_matrices(T)
    trail = [tip + [0, 0, 0.001 * i] for i in range(3)]
    for p in trail:
        sc.add_tip(p)
    ents = _entities(sc.scene_update(123))
    pos = ents['tip']['spheres'][0]['pose']['position']
    np.testing.assert_allclose([pos['x'], pos['y'], pos['z']], trail[-1])
    np.testing.assert_allclose(_pts(ents['trail']['lines'][0]), trail)
    g = ents['goal']['spheres'][0]['pose']['position']
    np.testing.assert_allclose([g['x'], g['y'], g['z']], goal)
    cube = ents['obstacles']['cubes'][0]
    c, size = cube['pose']['position'], cube['size']
    np.testing.assert_allclose([c['x'], c['y'], c['z']], [0.040, 0.0, 0.050])
    np.testing.assert_allclose([size['y'], size['z']], [0.020, 0.060])
    tfs = {t['child_frame_id']: t for t in sc.frame_transforms(123)}
    assert set(tfs) == {f'plate_{i}' for i in range(N + 1)} | {'tip'}
    for i in range(N + 1):
        t = tfs[f'plate_{i}']
        q, p = t['rotation'], t['translation']
        M = pose_matrix((p['x'], p['y'], p['z']), (q['x'], q['y'], q['z'], q['w']))
        np.testing.assert_allclose(M, T[i], atol=1e-12)
    d = tip_goal_distance(trail[-1], goal)
    assert d['distance_mm'] == pytest.approx(np.linalg.norm(trail[-1] - goal) * 1e3)
    ts = tendon_state(['vsj_1_1', 'tendon_2', 'tendon_1', 'tendon_3'], [9.0, 0.002, 0.001, 0.0],
                      [9.0, 2.0, 1.0, float('nan')])
    assert ts == {'displacement_mm': [1.0, 2.0, 0.0], 'tension': [1.0, 2.0, 0.0]}


# a scene of three boxes, one turned, one a wall (0 thick): what a user places around the arm
THREE = Scene((Box((60.0, 40.0, 20.0), (10.0, 30.0, 40.0)),
               Box((-45.0, 12.0, 150.0), (14.0, 30.0, 40.0), yaw_deg=30.0),
               Box((0.0, -70.0, 25.0), (0.0, 60.0, 50.0), yaw_deg=-120.0)))


def _cube_corners(cube):
    """The 8 corners (m) of a drawn cube: its pose and size, by scipy's quaternion."""
    q, c, s = cube['pose']['orientation'], cube['pose']['position'], cube['size']
    R = Rotation.from_quat([q['x'], q['y'], q['z'], q['w']]).as_matrix()
    half = np.array([s['x'], s['y'], s['z']]) / 2
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    return np.array([c['x'], c['y'], c['z']]) + (signs * half) @ R.T


def test_scene_boxes_are_drawn_turned_and_a_new_scene_replaces_them(straight):
    T, tip = straight
    sc = _scene(T, tip, obstacles=[Rectangle(-25.0, -30.0, 30.0, 0.0, 50.0)])   # a task wall
    wall = _entities(sc.scene_update(0))['obstacles']['cubes']
    assert len(wall) == 1
    np.testing.assert_allclose(_cube_corners(wall[0]).min(0), [-25.25e-3, -0.030, 0.0],
                               atol=1e-12)                   # drawn 0.5 mm thick
    np.testing.assert_allclose(_cube_corners(wall[0]).max(0), [-24.75e-3, 0.030, 0.050],
                               atol=1e-12)
    sc.set_obstacles(THREE)                                  # a new scene arrives
    cubes = _entities(sc.scene_update(1))['obstacles']['cubes']
    assert len(cubes) == 3
    for box, cube in zip(THREE.boxes, cubes):
        # the box's corners turned about its centre (scipy, degrees), against the drawn ones
        R = Rotation.from_euler('z', box.yaw_deg, degrees=True).as_matrix()
        size = np.where(np.asarray(box.size) == 0.0, 0.5, box.size)
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        want = (np.asarray(box.center) + (signs * size / 2) @ R.T) * MM
        np.testing.assert_allclose(_cube_corners(cube), want, atol=1e-12)
    # the turned box's long side (30 mm, its own y) points 30 degrees past the world y axis
    q = cubes[1]['pose']['orientation']
    assert 2 * np.degrees(np.arctan2(q['z'], q['w'])) == pytest.approx(30.0)
    sc.set_obstacles(Scene(()))                              # boxes removed: the entity empties
    assert _entities(sc.scene_update(2))['obstacles']['cubes'] == []


def _decoded_pb_class():
    fds = descriptor_pb2.FileDescriptorSet.FromString(
        sdk.SceneUpdate.get_schema().data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName('foxglove.SceneUpdate'))


def test_protobuf_and_cdr_encodings_decode_independently(bent):
    T, tip = bent
    sc = _scene(T, tip, goal=[0.05, 0.0, 0.15])
    sc.set_stiffness(np.linspace(0.4, 2.5, 3 * N))
    d = sc.scene_update(1_700_000_000_123_456_789)
    pb = _decoded_pb_class().FromString(sdk.scene_update(d).encode())
    foxglove_msgs.register()
    schema_text = message_definition(foxglove_msgs.SCENE_UPDATE)
    decode = DecoderFactory().decoder_for('cdr', Schema(
        id=1, name=foxglove_msgs.SCENE_UPDATE, encoding='ros2msg', data=schema_text.encode()))
    ros = decode(serialize(foxglove_msgs.SCENE_UPDATE, d))
    want = _entities(d)
    for got in (pb.entities, ros.entities):
        assert [e.id for e in got] == list(want)
        for e in got:
            w = want[e.id]
            assert e.frame_id == 'base_link'
            for kind in ('lines', 'spheres', 'cubes'):
                assert len(getattr(e, kind)) == len(w[kind])
            for gl, wl in zip(e.lines, w['lines']):
                np.testing.assert_allclose([[p.x, p.y, p.z] for p in gl.points], _pts(wl))
                assert int(gl.type) == wl['type']
                assert len(gl.colors) == len(wl['colors'])
            for gs, ws in zip(e.spheres, w['spheres']):
                assert gs.pose.position.x == ws['pose']['position']['x']
    assert pb.entities[0].timestamp.nanos == 123_456_789
    assert ros.entities[0].timestamp.nanosec == 123_456_789


def _episode(perturb_mm: float = 0.0):
    fm = ForwardModel(n_modules=N)
    S = np.full(3 * N, 0.8)
    cmds = np.array([[0.0, 0.0, 0.0]] + [[4.0 * k, 2.0 * k, 0.0] for k in range(1, 8)])
    eq, tips = fm.solve(cmds[0], S), []
    for c in cmds:
        eq = fm.solve(c, S, start=eq)
        tips.append(np.asarray(eq.tip_position, float).copy())
    tips = np.asarray(tips)
    tips[-1, 0] += perturb_mm
    return SimpleNamespace(tips=tips, commands=cmds, collisions=np.zeros(len(cmds), bool),
                           stiffness=S, goal=np.array([-50.0, 0.0, 50.0]),
                           obstacles=[Rectangle(-30.0, -20.0, 20.0, 0.0, 40.0)],
                           summary=lambda: {'steps': len(cmds) - 1})


def test_offline_episode_replays_in_3d(tmp_path):
    path = write_offline_episode(_episode(), tmp_path / 'ep.mcap', n_modules=N)
    msgs, types, counts = read_bag(path)
    assert types['/viz/scene'] == foxglove_msgs.SCENE_UPDATE
    assert counts['/viz/scene'] == counts['/tip_pose'] == 8
    for (t_s, sc), (t_p, tip) in zip(msgs['/viz/scene'], msgs['/tip_pose']):
        assert t_s == t_p
        ents = {e.id: e for e in sc.entities}
        p, q = ents['tip'].spheres[0].pose.position, tip.pose.position
        assert (p.x, p.y, p.z) == (q.x, q.y, q.z)
        assert {'links', 'chords', 'plates', 'trail', 'goal', 'obstacles'} <= set(ents)
    assert len(ents['trail'].lines[0].points) == 8
    assert read_metadata(path)['origami_eval']['scene'] == 'viz/scene written'


def test_offline_episode_without_a_matching_model_has_no_scene(tmp_path):
    path = write_offline_episode(_episode(perturb_mm=1.0), tmp_path / 'ep.mcap', n_modules=N)
    _, types, _ = read_bag(path)
    assert '/viz/scene' not in types and '/tip_pose' in types
    why = read_metadata(path)['origami_eval']['scene']
    assert why.startswith('no scene: step 7: the re-solved tip is 1 mm')
