"""The recording format against independent references (no ROS communication).

* Schemas: the ``ros2msg`` text (rosbags' Kilted typestore) declares, section by section, the same
  fields as the ``.msg`` files the message wheels install, and its RIHS01 hash is the one rosidl
  generated into the wheels' ``.json`` type descriptions (what rclpy advertises and rosbag2
  records as ``topic_type_hash``).
* Files: ``mcap_ros2``'s decoder (not rosbags) decodes what was written; the ``rosbag2`` metadata
  record and the channels' ``topic_type_hash`` are there, as ``rosbag2_storage_mcap`` writes them.
* ``origami-topic-echo`` prints what ``ros2 topic echo`` prints: a PyYAML block dump of the fields
  in declaration order, ``---`` after each message.
"""
from __future__ import annotations

import json
import re
import sys
from pathlib import Path

import pytest
import yaml
from geometry_msgs.msg import PoseStamped
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from origami_ros.cli.topic_echo import format_message
from origami_ros.recording import EpisodeWriter, message_definition, read_metadata, type_hash

SHARE = Path(sys.prefix) / 'share'
TYPES = ['geometry_msgs/msg/PoseStamped', 'geometry_msgs/msg/PoseArray',
         'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64MultiArray', 'std_msgs/msg/Bool',
         'std_msgs/msg/String', 'visualization_msgs/msg/MarkerArray']
SEP = '=' * 80


def _msg_fields(text: str) -> list[tuple[str, str]]:
    """``(type, name)`` of every field line of ``.msg`` text (comments, constants dropped)."""
    out = []
    for line in text.splitlines():
        line = line.split('#', 1)[0].strip()
        if not line:
            continue
        typ, rest = line.split(None, 1)
        name = re.split(r'[\s=]', rest.strip(), maxsplit=1)[0]
        if '=' in rest and not re.match(r'^\w+\s', rest.strip()):   # a constant NAME=value
            continue
        out.append((typ.split('/')[-1], name))
    return out


def _wheel_msg(full: str) -> str:
    pkg, _, typ = full.split('/')
    return (SHARE / pkg / 'msg' / f'{typ}.msg').read_text()


@pytest.mark.parametrize('full', TYPES)
def test_schema_text_declares_the_wheels_fields(full):
    text = message_definition(full)
    sections = text.split(SEP + '\n')
    own, deps = sections[0], sections[1:]
    assert _msg_fields(own) == _msg_fields(_wheel_msg(full))
    seen = set()
    for sec in deps:
        head, body = sec.split('\n', 1)
        assert head.startswith('MSG: ')
        pkg, typ = head[5:].split('/')
        dep = f'{pkg}/msg/{typ}'
        assert dep not in seen                      # each dependency once
        seen.add(dep)
        assert _msg_fields(body) == _msg_fields(_wheel_msg(dep)), dep


@pytest.mark.parametrize('full', TYPES)
def test_type_hash_is_rosidls(full):
    pkg, _, typ = full.split('/')
    desc = json.loads((SHARE / pkg / 'msg' / f'{typ}.json').read_text())
    want = {h['type_name']: h['hash_string'] for h in desc['type_hashes']}[full]
    assert type_hash(full) == want


def test_file_has_rosbag2_metadata_and_type_hashes_and_decodes_elsewhere(tmp_path):
    path = tmp_path / 'ep.mcap'
    with EpisodeWriter(path, metadata={'extra': {'k': 'v'}}) as w:
        p = PoseStamped()
        p.header.frame_id = 'base_link'
        p.pose.position.x, p.pose.orientation.w = 0.012, 1.0
        w.write('/tip_pose', p, 100)
        w.write('/joint_states', JointState(name=['tendon_1'], position=[0.003], effort=[1.5]),
                101)
        w.write('/vsj_temperature', {'data': [25.0, 61.5]}, 102,
                type_name='std_msgs/msg/Float64MultiArray')
    meta = read_metadata(path)
    assert meta['rosbag2'] == {'ROS_DISTRO': 'kilted'} and meta['extra'] == {'k': 'v'}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert ch.metadata['topic_type_hash'] == type_hash(schema.name)
            assert 'reliability: reliable' in ch.metadata['offered_qos_profiles']
        got = {ch.topic: m for _, ch, _, m in reader.iter_decoded_messages()}
    assert got['/tip_pose'].header.frame_id == 'base_link'
    assert got['/tip_pose'].pose.position.x == 0.012
    assert list(got['/joint_states'].name) == ['tendon_1']
    assert list(got['/joint_states'].effort) == [1.5]
    assert list(got['/vsj_temperature'].data) == [25.0, 61.5]


def test_topic_echo_prints_a_block_yaml_dump_in_field_order():
    p = PoseStamped()
    p.header.frame_id = 'base_link'
    p.pose.position.z = 0.1875
    text = format_message(p)
    assert text.endswith('\n---')
    body = text[:-len('---')]
    assert yaml.safe_load(body) == {
        'header': {'stamp': {'sec': 0, 'nanosec': 0}, 'frame_id': 'base_link'},
        'pose': {'position': {'x': 0.0, 'y': 0.0, 'z': 0.1875},
                 'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}}}
    assert [ln for ln in body.splitlines() if not ln.startswith(' ')] == ['header:', 'pose:']
    arr = format_message(Float64MultiArray(data=[0.1, 0.2]))
    assert '\ndata:\n- 0.1\n- 0.2\n---' in arr and 'dim: []' in arr
