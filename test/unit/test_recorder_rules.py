"""The episode recorder's ROS-free rules: file names, the mid-episode record, type and QoS."""
from types import SimpleNamespace as NS

import pytest

from origami_ros.recording.episode_metadata import (
    episode_start_metadata,
    first_tendons_mm,
    next_episode_path,
)
from origami_ros.recording.topic_choice import RECORD_DEPTH, graph_type, recording_qos

BE, REL, TL, VOL = 'best_effort', 'reliable', 'transient_local', 'volatile'


def _pub(rel=REL, dur=VOL, depth=10, typ='std_msgs/msg/String', node=('sim_node', '/')):
    return NS(qos_profile=NS(reliability=rel, durability=dur, depth=depth), topic_type=typ,
              node_name=node[0], node_namespace=node[1])


def test_first_tendons_in_mm_missing_ones_zero():
    # joint_states carry metres; a missing tendon counts as released
    assert first_tendons_mm(['tendon_2', 'fold_1', 'tendon_1'], [0.010, 0.5, 0.002]) == \
        pytest.approx([2.0, 10.0, 0.0])


def test_mid_episode_record():
    assert episode_start_metadata(None, 0.5)['starts_mid_episode'] == 'unknown'
    released = episode_start_metadata([0.1, 0.0, 0.4], 0.5)
    assert released['starts_mid_episode'] == 'false'
    pulled = episode_start_metadata([0.1, 0.6, 0.0], 0.5)
    assert pulled['starts_mid_episode'] == 'true'
    assert pulled['first_tendon_displacement_mm'] == '0.100, 0.600, 0.000'
    assert '0.5 mm' in pulled['reason']


def test_next_path_skips_taken_names(tmp_path):
    out = tmp_path / 'new' / 'dir'
    p0, i = next_episode_path(out, 'ep', 0)
    assert out.is_dir() and p0.parent == out and p0.name.startswith('ep_') and i == 1
    assert p0.name.endswith('_000.mcap')
    p0.touch()                                   # a finished file
    p0.with_name(p0.name.replace('_000', '_001') + '.partial').touch()   # one being written
    p2, i = next_episode_path(out, 'ep', 0)
    if p2.name[:-9] == p0.name[:-9]:             # same second: both names are skipped
        assert p2.name.endswith('_002.mcap') and i == 3


def test_graph_type_publishers_then_other_subscribers():
    me = ('episode_recorder', '/')
    assert graph_type([_pub()], [], me) == ('std_msgs/msg/String', '')
    # no publisher: another node's subscription names the type, the recorder's own does not
    assert graph_type([], [_pub(node=me)], me) == (None, 'no publisher yet')
    assert graph_type([], [_pub(node=me), _pub(typ='a/msg/B')], me) == ('a/msg/B', '')
    typ, why = graph_type([_pub(), _pub(typ='a/msg/B')], [], me)
    assert typ is None and 'several types' in why


def test_recording_qos_like_ros2_bag_record():
    assert recording_qos([], BE, TL) is None
    assert recording_qos([_pub(), _pub(rel=BE)], BE, TL) == (True, False, RECORD_DEPTH)
    assert recording_qos([_pub(dur=TL), _pub(dur=TL, depth=500)], BE, TL) == (False, True, 500)
    assert recording_qos([_pub(dur=TL), _pub()], BE, TL)[1] is False
