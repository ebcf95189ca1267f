"""live_view between real processes, read by a client written against the Foxglove protocol.

A ``sim_node`` process publishes the arm; a ``live_view`` process serves it. The client here is
not the SDK: it speaks the Foxglove WebSocket protocol with the ``websockets`` library
(subprotocol ``foxglove.sdk.v1``, the one the SDK's server tests use): it reads ``serverInfo``
and ``advertise``, sends ``subscribe``, and decodes the binary message-data frames (opcode 1,
uint32 subscription id, uint64 log time, payload) itself: protobuf with ``google.protobuf``
from the schema the server advertised, JSON with ``json``. The decoded tip sphere, transforms and
plot values must match ``/tip_pose`` / ``/joint_states`` as a ROS subscriber receives them, and
the goal distance must match the task's goal in ``config/tasks.yaml`` (read here directly).
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from origami_ros.envs.collision import Box
from origami_ros.envs.scene import Scene
from origami_ros.nodes.live_view import QOS_STATUS
from origami_ros.nodes.scene_topic import QOS_SCENE, scene_to_marker_array

from foxglove_client import SUBPROTOCOL, FoxgloveClient, connect_live
from ros_helpers import float_array

SIM = 'origami_ros.nodes.sim_node'
LIVE = 'origami_ros.nodes.live_view'
TASK = 'one_obstacle'
REPO = Path(__file__).resolve().parents[2]
CHANNELS = {'/viz/scene': 'foxglove.SceneUpdate', '/viz/tf': 'foxglove.FrameTransforms',
            '/viz/tip_goal': 'origami_ros.TipGoal', '/viz/tendons': 'origami_ros.Tendons',
            '/viz/vsj': 'origami_ros.Vsj', '/viz/planner_status': 'origami_ros.PlannerStatus'}
COMMAND = [0.020, 0.004, 0.0]
STATUS = {'state': 'planning', 'goal_mm': [-50.0, 0.0, 50.0]}
# three boxes, one turned, clear of the (nearly straight) arm
THREE = Scene((Box((60.0, 40.0, 20.0), (10.0, 30.0, 40.0)),
               Box((-45.0, 12.0, 150.0), (14.0, 30.0, 40.0), yaw_deg=30.0),
               Box((0.0, -70.0, 25.0), (2.0, 60.0, 50.0), yaw_deg=-120.0)))


@pytest.fixture(scope='module')
def rig(module_process, test_node):
    tn = test_node
    sim = module_process(SIM, params={'rate_hz': 50.0, 'marker_rate_hz': 0.0, 'task': TASK,
                                      'initial_stiffness': [0.8]})  # soft: the pull bends it
    live = module_process(LIVE, params={'port': 0, 'task': TASK, 'scene_rate_hz': 20.0})
    assert live.wait_for_output('Foxglove WebSocket server on', 60), live.output()
    port = int(re.search(r'ws://127\.0\.0\.1:(\d+)', live.output()).group(1))
    tips = tn.collect(PoseStamped, '/tip_pose')
    joints = tn.collect(JointState, '/joint_states')
    cmd = tn.publisher(type(float_array([0.0])), '/tendon_command')
    status = tn.publisher(String, '/goal_status', QOS_STATUS)        # as policy_node does
    status.publish(String(data=json.dumps(STATUS)))
    assert tn.wait_for_publisher('/tip_pose', 90), sim.output()
    assert tn.wait_for_subscriber('/tendon_command', 10)
    cmd.publish(float_array(COMMAND))

    def settled():
        if len(tips) < 5:
            return False
        xy = np.array([[m.pose.position.x, m.pose.position.y] for m in list(tips)[-5:]])
        return np.hypot(*xy[-1]) > 1e-3 and np.ptp(xy, axis=0).max() < 1e-12
    assert tn.spin_until(settled, 30), 'the arm did not settle on the command'
    return dict(tn=tn, sim=sim, live=live, port=port, tips=tips, joints=joints)


def test_advertises_every_channel_with_its_schema(rig):
    with connect_live(rig['port']) as ws:
        c = FoxgloveClient(ws)
        c.read_control(lambda: set(CHANNELS) <= set(c.channels))
        assert c.server_info is not None and c.ws.subprotocol == SUBPROTOCOL
        assert {t: c.channels[t]['schemaName'] for t in CHANNELS} == CHANNELS
        assert c.channels['/viz/scene']['encoding'] == 'protobuf'
        assert c.channels['/viz/tip_goal']['encoding'] == 'json'
        assert c.channels['/viz/tip_goal']['schemaEncoding'] == 'jsonschema'


def test_scene_and_plots_match_the_ros_topics(rig):
    tn = rig['tn']
    with connect_live(rig['port']) as ws:
        c = FoxgloveClient(ws)
        c.read_control(lambda: set(CHANNELS) <= set(c.channels))
        c.subscribe(['/viz/scene', '/viz/tf', '/viz/tip_goal', '/viz/tendons', '/viz/vsj',
                     '/viz/planner_status'])
        got = c.messages(3.0)
    tn.spin_for(0.2)
    tip = rig['tips'].last.pose.position
    tip = np.array([tip.x, tip.y, tip.z])
    goal = np.asarray(yaml.safe_load((REPO / 'config' / 'tasks.yaml').read_text())['tasks'][
        TASK]['goal'], float) * 1e-3

    assert len(got['/viz/scene']) >= 10, {k: len(v) for k, v in got.items()}
    scene = got['/viz/scene'][-1][1]
    ents = {e.id: e for e in scene.entities}
    assert {'links', 'chords', 'plates', 'tip', 'trail', 'goal', 'obstacles'} <= set(ents)
    p = ents['tip'].spheres[0].pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], tip, atol=1e-12)
    g = ents['goal'].spheres[0].pose.position
    np.testing.assert_allclose([g.x, g.y, g.z], goal, atol=1e-12)
    assert len(ents['chords'].lines[0].colors) == 2 * 15        # coloured, both chord ends
    tf = {t.child_frame_id: t for t in got['/viz/tf'][-1][1].transforms}
    tr = tf['tip'].translation
    np.testing.assert_allclose([tr.x, tr.y, tr.z], tip, atol=1e-12)
    assert tf['plate_0'].parent_frame_id == 'base_link'

    tg = got['/viz/tip_goal'][-1][1]
    np.testing.assert_allclose([tg['tip_mm'][k] for k in 'xyz'], tip * 1e3, atol=1e-9)
    assert tg['distance_mm'] == pytest.approx(np.linalg.norm(tip - goal) * 1e3, abs=1e-9)
    js = rig['joints'].last
    td = got['/viz/tendons'][-1][1]
    np.testing.assert_allclose(td['displacement_mm'], np.asarray(js.position[:3]) * 1e3,
                               atol=1e-9)
    np.testing.assert_allclose(td['tension'], js.effort[:3], atol=1e-12)
    assert np.asarray(td['displacement_mm']).max() > 1.0        # the arm was pulled
    # published before the client came: the latest status is re-sent
    assert got['/viz/planner_status'] and got['/viz/planner_status'][-1][1] == STATUS
    vsj = got['/viz/vsj'][-1][1]
    assert len(vsj['stiffness']) == 15 and len(vsj['temperature_c']) == 15


def _corners(cube):
    """A drawn cube's 8 corners (m), by scipy's quaternion."""
    q, c, s = cube.pose.orientation, cube.pose.position, cube.size
    R = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    return np.array([c.x, c.y, c.z]) + (signs * [s.x / 2, s.y / 2, s.z / 2]) @ R.T


def _last_obstacles(port, seconds=1.5):
    with connect_live(port) as ws:
        c = FoxgloveClient(ws)
        c.read_control(lambda: '/viz/scene' in c.channels)
        c.subscribe(['/viz/scene'])
        got = c.messages(seconds)
    assert got['/viz/scene'], 'no /viz/scene'
    return {e.id: e for e in got['/viz/scene'][-1][1].entities}['obstacles'].cubes


def test_obstacles_are_the_task_walls_then_the_scene_boxes(rig):
    # the task's wall, read from config/tasks.yaml: [x, y_min, y_max, z_min, z_max] mm
    x, y0, y1, z0, z1 = yaml.safe_load((REPO / 'config' / 'tasks.yaml').read_text())['tasks'][
        TASK]['obstacles'][0]
    cubes = _last_obstacles(rig['port'])
    assert len(cubes) == 1
    k = _corners(cubes[0])
    np.testing.assert_allclose(k.min(0), [x * 1e-3 - 2.5e-4, y0 * 1e-3, z0 * 1e-3], atol=1e-12)
    np.testing.assert_allclose(k.max(0), [x * 1e-3 + 2.5e-4, y1 * 1e-3, z1 * 1e-3], atol=1e-12)
    # a scene on /scene (as a user publishes it): the view draws its boxes instead
    pub = rig['tn'].publisher(MarkerArray, '/scene', qos=QOS_SCENE)
    pub.publish(scene_to_marker_array(THREE))
    rig['tn'].spin_for(0.5)
    cubes = _last_obstacles(rig['port'])
    assert len(cubes) == 3
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    for box, cube in zip(THREE.boxes, cubes):
        R = Rotation.from_euler('z', box.yaw_deg, degrees=True).as_matrix()
        want = (np.asarray(box.center) + (signs * np.asarray(box.size) / 2) @ R.T) * 1e-3
        np.testing.assert_allclose(_corners(cube), want, atol=1e-12)


def test_sigint_exits_cleanly(rig):
    live = rig['live']
    assert live.stop() == 0, live.output()
    assert 'Traceback' not in live.output()
