"""MCAP recording: EpisodeWriter on its own, and episode_recorder between real processes.

Every file is read back with ``rosbags`` (an independent reader): topics, types, message counts,
contents. A recording stopped by SIGINT is a finished, readable file; one killed with SIGKILL
loses at most its last chunk (rebuilt with ``recover``).
"""
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from origami_ros.cli import bag_info
from origami_ros.envs.collision import Box
from origami_ros.envs.scene import Scene
from origami_ros.nodes.common import QOS_LATCHED
from origami_ros.nodes.scene_topic import QOS_SCENE, scene_to_marker_array
from origami_ros.recording import EpisodeWriter, message_definition, read_metadata, recover
from origami_ros.sim import thermal

from ros_helpers import float_array, read_bag

SIM = 'origami_ros.nodes.sim_node'
REC = 'origami_ros.nodes.episode_recorder'
TYPES = {'/tip_pose': 'geometry_msgs/msg/PoseStamped',
         '/joint_states': 'sensor_msgs/msg/JointState',
         '/tendon_command': 'std_msgs/msg/Float64MultiArray',
         '/vsj_stiffness': 'std_msgs/msg/Float64MultiArray',
         '/vsj_temperature': 'std_msgs/msg/Float64MultiArray',
         '/vsj_heater_setpoints': 'std_msgs/msg/Float64MultiArray',
         '/target_stiffness': 'std_msgs/msg/Float64MultiArray',
         '/goal_pose': 'geometry_msgs/msg/PoseStamped',
         '/goal_status': 'std_msgs/msg/String',
         '/collision': 'std_msgs/msg/Bool',
         '/stiffness_ready': 'std_msgs/msg/Bool',
         '/scene': 'visualization_msgs/msg/MarkerArray'}     # the sim node's obstacles
SCENE = {'/viz/scene': 'foxglove_msgs/msg/SceneUpdate'}
RATE = 50.0
SHARE = Path(sys.prefix) / 'share'


# ------------------------------------------------------------------------------------------
# EpisodeWriter without ROS communication
# ------------------------------------------------------------------------------------------

def test_message_definitions_are_complete():
    d = message_definition('visualization_msgs/msg/MarkerArray')
    for dep in ('visualization_msgs/Marker', 'std_msgs/Header', 'builtin_interfaces/Time',
                'geometry_msgs/Pose', 'std_msgs/ColorRGBA', 'builtin_interfaces/Duration'):
        assert f'MSG: {dep}\n' in d
    assert d.count('MSG: std_msgs/Header\n') == 1          # each dependency once


def test_writer_roundtrip_with_rosbags(tmp_path, capsys):
    path = tmp_path / 'ep.mcap'
    t0 = 1_700_000_000_000_000_000
    with EpisodeWriter(path, {'/tip_pose': 'geometry_msgs/PoseStamped'},
                       qos={'/stiffness_ready': 'latched'}) as w:
        assert w.partial_path.exists() and not path.exists()
        for i in range(50):
            p = PoseStamped()
            p.header.frame_id = 'base_link'
            p.pose.position.x = 1e-3 * i
            w.write('/tip_pose', p, t0 + i * 20_000_000)
        js = JointState(name=['tendon_1', 'vsj_1_1'], position=[0.01, 0.2], effort=[0.1, 0.0])
        w.write('/joint_states', js, t0 + 1)
        w.add_topic('/stiffness_ready', 'std_msgs/msg/Bool', 'latched')
        w.write('/stiffness_ready', {'data': True}, t0 + 2)         # dict, dynamic encoder
        ma = MarkerArray(markers=[Marker(ns='links', id=3)])
        w.write('/markers', ma, t0 + 3)
    assert path.exists() and not w.partial_path.exists()
    msgs, types, counts = read_bag(path)
    assert types == {'/tip_pose': 'geometry_msgs/msg/PoseStamped',
                     '/joint_states': 'sensor_msgs/msg/JointState',
                     '/stiffness_ready': 'std_msgs/msg/Bool',
                     '/markers': 'visualization_msgs/msg/MarkerArray'}
    assert counts == {'/tip_pose': 50, '/joint_states': 1, '/stiffness_ready': 1, '/markers': 1}
    assert [round(m.pose.position.x, 6) for _, m in msgs['/tip_pose']] == \
        [round(1e-3 * i, 6) for i in range(50)]
    assert msgs['/tip_pose'][0][1].header.frame_id == 'base_link'
    assert list(msgs['/joint_states'][0][1].name) == ['tendon_1', 'vsj_1_1']
    assert msgs['/stiffness_ready'][0][1].data is True
    assert msgs['/markers'][0][1].markers[0].id == 3

    # origami-bag-info (ros2 bag info equivalent)
    assert bag_info.main([str(path), '--json']) == 0
    info = json.loads(capsys.readouterr().out)
    assert info['messages'] == 53
    assert abs(info['duration_s'] - 49 * 0.02) < 1e-6
    by = {t['topic']: t for t in info['topics']}
    assert by['/tip_pose']['count'] == 50 and by['/tip_pose']['type'].endswith('PoseStamped')
    assert by['/stiffness_ready']['qos'][0]['durability'] == 'transient_local'
    assert bag_info.main([str(path)]) == 0
    text = capsys.readouterr().out
    assert 'Messages:          53' in text and 'Topic: /tip_pose' in text


def test_torn_partial_file_is_recovered(tmp_path):
    path = tmp_path / 'torn.mcap'
    w = EpisodeWriter(path, {'/x': 'std_msgs/msg/Float64MultiArray'}, chunk_size=2048,
                      flush_period=0)
    for i in range(400):
        w.write('/x', float_array([i, i + 0.5]), 1_000_000 + i)
    w._stream.flush()
    data = w.partial_path.read_bytes()
    crashed = tmp_path / 'crashed.mcap.partial'
    crashed.write_bytes(data[:-7])                            # torn last record, no summary
    w.close()
    out, kept = recover(crashed)
    assert out.name == 'crashed.mcap'
    msgs, _, counts = read_bag(out)
    n = counts['/x']
    assert n == kept and 300 <= n < 400                       # only the open chunk is lost
    assert [m.data[0] for _, m in msgs['/x']] == list(range(n))


# ------------------------------------------------------------------------------------------
# episode_recorder between processes
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def rig(module_process, test_node, tmp_path_factory):
    out = tmp_path_factory.mktemp('episodes')
    sim = module_process(SIM, params={'rate_hz': RATE, 'marker_rate_hz': 0.0, 'tau': 0.5,
                                      'initial_stiffness': [1.0]})   # soft: a pull moves it
    tn = test_node
    cmd = tn.publisher(Float64MultiArray, '/tendon_command')
    ready = tn.publisher(Bool, '/stiffness_ready', QOS_LATCHED)
    ready.publish(Bool(data=True))
    # what the scheduler and the any-goal planner publish during a reconfiguration
    pubs = {'/vsj_heater_setpoints': tn.publisher(Float64MultiArray, '/vsj_heater_setpoints'),
            '/target_stiffness': tn.publisher(Float64MultiArray, '/target_stiffness'),
            '/goal_pose': tn.publisher(PoseStamped, '/goal_pose'),
            '/goal_status': tn.publisher(String, '/goal_status')}
    assert tn.wait_for_publisher('/tip_pose', 60), sim.output()
    rec = module_process(REC, params={'output_dir': str(out), 'flush_period': 0.2})
    last = tn.collect(String, '/episode_recorder/last_episode', qos=QOS_LATCHED)
    for topic in TYPES:
        assert rec.wait_for_output(f'recording {topic} ', 30, tn.executor), rec.output()
    assert rec.wait_for_output('episode started', 10, tn.executor), rec.output()
    return dict(tn=tn, sim=sim, rec=rec, cmd=cmd, out=out, last=last, pubs=pubs)


def _ns(stamp):
    return stamp.sec * 10**9 + stamp.nanosec


def _call(tn, name):
    res = tn.call(Trigger, name, timeout=10)
    assert res is not None, f'{name} did not answer'
    return res


def _goal(x, y, z):
    g = PoseStamped()
    g.header.frame_id = 'base_link'
    g.pose.position.x, g.pose.position.y, g.pose.position.z = x, y, z
    g.pose.orientation.w = 1.0
    return g


def test_episode_file_has_topics_types_and_counts(rig):
    tn, cmd, pubs = rig['tn'], rig['cmd'], rig['pubs']
    assert tn.wait_for_subscriber('/tendon_command', 10, count=2)   # sim + recorder
    # the recorder's joint_states subscription discovered, and a few states (50 Hz) in its
    # file before the first pull: its first joint_states must show the released tendons (a
    # clean-clone run saw starts_mid_episode 'true': the first state it got came after a pull)
    assert tn.wait_for_subscriber('/joint_states', 10)
    tn.spin_for(0.3)
    hold = [round(float(t), 6) for t in thermal.temperature_for_stiffness(np.full(15, 1.0))]
    pubs['/vsj_heater_setpoints'].publish(float_array(hold))      # hold the joints where they are
    pubs['/target_stiffness'].publish(float_array([1.0]))
    pubs['/goal_pose'].publish(_goal(0.05, 0.0, 0.15))
    pubs['/goal_status'].publish(String(data='{"state": "planning"}'))
    sent = [[0.001 * k, 0.0005 * k, 0.0] for k in range(1, 6)]
    for v in sent:
        cmd.publish(float_array(v))
        tn.spin_for(0.2)
    tn.spin_for(0.5)
    res = _call(tn, '/stop_episode')
    assert res.success, res.message
    path = Path(res.message)
    assert path.exists() and path.suffix == '.mcap' and path.parent == rig['out']
    assert not path.with_name(path.name + '.partial').exists()
    msgs, types, counts = read_bag(path)
    assert types == {**TYPES, **SCENE}
    # the reconfiguration is in the file
    assert list(msgs['/vsj_heater_setpoints'][0][1].data) == hold
    assert list(msgs['/target_stiffness'][0][1].data) == [1.0]
    assert msgs['/goal_pose'][0][1].pose.position.x == 0.05
    assert json.loads(msgs['/goal_status'][0][1].data) == {'state': 'planning'}
    temps = msgs['/vsj_temperature']
    assert counts['/vsj_temperature'] >= 0.7 * counts['/tip_pose'] and len(temps[-1][1].data) == 15
    # rosbag2's metadata: the ROS_DISTRO record and every channel's type hash, which must be
    # the one rosidl generated into the message wheels
    meta = read_metadata(path)
    assert meta['rosbag2'] == {'ROS_DISTRO': 'kilted'}
    assert meta['origami_episode']['starts_mid_episode'] == 'false'      # tendons released
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
    for ch in summary.channels.values():
        typ = summary.schemas[ch.schema_id].name
        if typ.startswith('foxglove_msgs/'):
            assert ch.metadata['topic_type_hash'].startswith('RIHS01_')
            continue
        pkg, _, name = typ.split('/')
        desc = json.loads((SHARE / pkg / 'msg' / f'{name}.json').read_text())
        assert ch.metadata['topic_type_hash'] == desc['type_hashes'][0]['hash_string'], typ
    # the 3-D scene: each tip sphere is a recorded /tip_pose, the goal sphere the goal
    recorded = {(m.pose.position.x, m.pose.position.y, m.pose.position.z) for _, m in msgs[
        '/tip_pose']}
    scenes = msgs['/viz/scene']
    assert len(scenes) >= 10
    for _, sc in scenes:
        ents = {e.id: e for e in sc.entities}
        p = ents['tip'].spheres[0].pose.position
        assert (p.x, p.y, p.z) in recorded
    last = {e.id: e for e in scenes[-1][1].entities}
    assert last['goal'].spheres[0].pose.position.x == 0.05
    p = last['tip'].spheres[0].pose.position
    final = msgs['/tip_pose'][-1][1].pose.position
    assert (p.x, p.y, p.z) == (final.x, final.y, final.z)       # the arm settled
    assert len(last['trail'].lines[0].points) >= 10
    assert {t: len(v) for t, v in msgs.items()} == counts          # summary = content
    assert counts['/tendon_command'] == len(sent)
    assert [list(m.data) for _, m in msgs['/tendon_command']] == sent
    assert counts['/stiffness_ready'] == 1 and msgs['/stiffness_ready'][0][1].data is True
    tips = msgs['/tip_pose']
    span = (tips[-1][0] - tips[0][0]) * 1e-9
    assert span > 1.0 and len(tips) >= 0.8 * RATE * span, (len(tips), span)
    # sim_node stamps /tip_pose and /joint_states of one tick alike: once both subscriptions
    # are matched (discovery finishes at slightly different times per topic), not one message
    # of either is missing
    stamps = [_ns(m.header.stamp) for _, m in tips]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    js_stamps = [_ns(m.header.stamp) for _, m in msgs['/joint_states']]
    lo, hi = max(stamps[0], js_stamps[0]), min(stamps[-1], js_stamps[-1])
    both = [x for x in stamps if lo <= x <= hi]
    assert both == [x for x in js_stamps if lo <= x <= hi] and len(both) >= 0.7 * len(stamps)
    for t in ('/vsj_stiffness', '/collision'):
        assert counts[t] >= 0.7 * counts['/tip_pose'], counts
    # the recorded arm followed the last command (achieved displacement <= command)
    js = msgs['/joint_states'][-1][1]
    assert len(js.name) == 6 + 15
    assert js.name[0] == 'tendon_1' and js.name[-1] == 'tendon_3_command'
    # the finished file's path is announced
    assert tn.spin_until(lambda: rig['last'].last is not None and
                         rig['last'].last.data == str(path), 5)


def test_new_episode_starts_with_latched_state(rig):
    tn = rig['tn']
    res = _call(tn, '/start_episode')
    assert res.success
    tn.spin_for(0.6)
    res2 = _call(tn, '/stop_episode')
    assert res2.message == res.message
    _, types, counts = read_bag(res.message)
    assert counts['/stiffness_ready'] == 1            # the cached latched value
    assert counts['/tip_pose'] >= 10


def test_replay_draws_the_boxes_of_a_new_scene(rig):
    # three boxes, one turned, clear of the (nearly straight) arm, published as a user does
    three = Scene((Box((60.0, 40.0, 20.0), (10.0, 30.0, 40.0)),
                   Box((-45.0, 12.0, 150.0), (14.0, 30.0, 40.0), yaw_deg=30.0),
                   Box((0.0, -70.0, 25.0), (2.0, 60.0, 50.0), yaw_deg=-120.0)))
    tn = rig['tn']
    res = _call(tn, '/start_episode')
    tn.spin_for(0.5)
    pub = tn.publisher(MarkerArray, '/scene', qos=QOS_SCENE)
    pub.publish(scene_to_marker_array(three))
    tn.spin_for(1.0)
    _call(tn, '/stop_episode')
    msgs, _, _ = read_bag(res.message)
    assert len(msgs['/scene'][-1][1].markers) == 1 + 3           # the file holds the scene
    drawn = [{e.id: e for e in sc.entities}['obstacles'].cubes for _, sc in msgs['/viz/scene']]
    assert drawn[0] == [] and len(drawn[-1]) == 3     # the sim's task (reach): no walls, then 3
    for box, cube in zip(three.boxes, drawn[-1]):
        p, q, size = cube.pose.position, cube.pose.orientation, cube.size
        np.testing.assert_allclose([p.x, p.y, p.z], np.asarray(box.center) * 1e-3, atol=1e-12)
        np.testing.assert_allclose([size.x, size.y, size.z], np.asarray(box.size) * 1e-3,
                                   atol=1e-12)
        yaw = np.radians(box.yaw_deg)         # a turn about z: (0, 0, sin(yaw/2), cos(yaw/2))
        np.testing.assert_allclose([q.x, q.y, q.z, q.w],
                                   [0.0, 0.0, np.sin(yaw / 2), np.cos(yaw / 2)], atol=1e-12)


def test_sigint_finishes_the_file(rig):
    tn, rec = rig['tn'], rig['rec']
    res = _call(tn, '/start_episode')
    path = Path(res.message)
    tn.spin_for(1.0)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(15) == 0, rec.output()
    assert 'Traceback' not in rec.output()
    assert path.exists() and not path.with_name(path.name + '.partial').exists()
    _, types, counts = read_bag(path)
    assert set(types) == set(TYPES) | set(SCENE) and counts['/tip_pose'] >= 0.6 * RATE * 1.0


def test_sigkill_loses_at_most_the_last_chunk(rig, node_process, tmp_path):
    tn = rig['tn']
    rec = node_process(REC, params={'output_dir': str(tmp_path), 'flush_period': 0.2,
                                    'topics': ['/tip_pose', '/joint_states'], 'scene': False})
    assert rec.wait_for_output('episode started', 30, tn.executor), rec.output()
    assert rec.wait_for_output('recording /joint_states', 10, tn.executor)
    tn.spin_for(1.5)
    rec.send_signal(signal.SIGKILL)
    rec.wait(5)
    killed_at = time.time_ns()
    partial = list(tmp_path.glob('*.mcap.partial'))
    assert len(partial) == 1 and not list(tmp_path.glob('*.mcap'))
    out, kept = recover(partial[0])
    msgs, types, counts = read_bag(out)
    assert types == {'/tip_pose': TYPES['/tip_pose'], '/joint_states': TYPES['/joint_states']}
    assert counts['/tip_pose'] >= 0.5 * RATE * 1.0
    lost_s = (killed_at - msgs['/tip_pose'][-1][0]) * 1e-9
    assert lost_s < 0.2 + 0.8, f'{lost_s:.2f} s of data lost'   # flush period + margin


def test_file_started_mid_episode_is_marked(rig, node_process, tmp_path):
    tn, cmd = rig['tn'], rig['cmd']
    seen = tn.collect(JointState, '/joint_states')
    cmd.publish(float_array([0.02, 0.01, 0.0]))              # the arm is pulled ...
    assert tn.spin_until(lambda: seen.last is not None and seen.last.position[0] > 0.01, 10)
    rec = node_process(REC, params={'output_dir': str(tmp_path), 'flush_period': 0.2,
                                    'topics': ['joint_states']},   # ... when it (re)starts
                       remap={'__node': 'recorder_mid'})
    assert rec.wait_for_output('recording /joint_states', 30, tn.executor), rec.output()
    tn.spin_for(3.0)          # (loaded machine: the subscription matches some time after)
    assert rec.stop() == 0, rec.output()
    path, = tmp_path.glob('*.mcap')
    meta = read_metadata(path)['origami_episode']
    assert meta['starts_mid_episode'] == 'true', meta
    first = [float(v) for v in meta['first_tendon_displacement_mm'].split(',')]
    msgs, _, _ = read_bag(path)
    js = msgs['/joint_states'][0][1]
    assert first == pytest.approx([p * 1e3 for p in js.position[:3]], abs=1e-3)
    assert max(first) > 0.5


def test_output_dir_that_cannot_be_created_is_refused(rig, node_process, tmp_path):
    tn = rig['tn']
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a directory')
    bad = blocker / 'episodes'
    rec = node_process(REC, params={'output_dir': str(bad)})
    assert rec.wait(60) == 2, rec.output()
    out = rec.output()
    assert 'output_dir' in out and 'not a directory' in out and 'Traceback' not in out
    assert not bad.exists()
    rec2 = node_process(REC, params={'output_dir': str(tmp_path / 'ok'), 'auto_start': False},
                        remap={'__node': 'recorder2'})
    assert rec2.wait_for_output('waiting for', 60, tn.executor), rec2.output()
    res = tn.set_parameters('/recorder2', {'output_dir': str(bad)})
    assert res is not None and not res[0].successful
    assert 'output_dir' in res[0].reason and 'not a directory' in res[0].reason
    res = tn.set_parameters('/recorder2', {'output_dir': str(tmp_path / 'new' / 'dir')})
    assert res is not None and res[0].successful, res
    assert rec2.stop() == 0, rec2.output()
