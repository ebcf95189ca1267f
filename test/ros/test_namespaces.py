"""Namespaces separate arms: relative names in every node.

* Two ``sim_node`` processes in namespaces ``/arm1`` and ``/arm2`` on one domain: a command to
  one arm moves only that arm, a reset of the other resets only the other, and nothing is
  published under the global names.
* Every topic and service of every node, constructed in namespace ``/arm1``, resolves under
  ``/arm1`` (introspected from the node objects: nothing is left global).
"""
from __future__ import annotations

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from origami_ros.nodes import NODES, node_class
from origami_ros.nodes.common import param_overrides

from ros_helpers import float_array, module_domain_id, shipped_checkpoint, small_checkpoint

SIM = 'origami_ros.nodes.sim_node'
PULL = 0.02          # m on tendon 1 of arm1
SOFT = {'initial_stiffness': [0.4], 'marker_rate_hz': 0.0}   # soft joints: a pull moves the arm


def _tendons(msg: JointState) -> np.ndarray:
    idx = {n: i for i, n in enumerate(msg.name)}
    return np.array([msg.position[idx[f'tendon_{k}']] for k in (1, 2, 3)])


@pytest.fixture(scope='module')
def arms(module_process, test_node):
    procs = {ns: module_process(SIM, params=SOFT, remap={'__ns': f'/{ns}'}, name=f'sim_{ns}')
             for ns in ('arm1', 'arm2')}
    js = {ns: test_node.collect(JointState, f'/{ns}/joint_states', maxlen=500) for ns in procs}
    ok = test_node.spin_until(lambda: all(len(c) > 0 for c in js.values()), 90)
    assert ok, '\n'.join(p.output() for p in procs.values())
    return procs, js


def test_two_arms_on_one_domain_are_driven_independently(arms, test_node):
    procs, js = arms
    tn = test_node
    names = dict(tn.node.get_topic_names_and_types())
    for topic in ('/tip_pose', '/joint_states', '/tendon_command', '/vsj_stiffness'):
        assert topic not in names, f'{topic} is global: {sorted(names)}'
    assert '/arm1/tip_pose' in names and '/arm2/tip_pose' in names

    cmd = tn.publisher(type(float_array([])), '/arm1/tendon_command')
    assert tn.publish_when_matched(cmd, float_array([PULL, 0.0, 0.0]), 10)
    moved = tn.spin_until(lambda: _tendons(js['arm1'].last)[0] > 0.9 * PULL, 20)
    assert moved, procs['arm1'].output()
    tn.spin_for(0.5)
    np.testing.assert_allclose(_tendons(js['arm2'].last), 0.0, atol=1e-12)

    res = tn.call(Trigger, '/arm2/reset', timeout=10)
    assert res is not None and res.success
    tn.spin_for(0.5)
    assert _tendons(js['arm1'].last)[0] > 0.9 * PULL, 'a reset of arm2 moved arm1'
    res = tn.call(Trigger, '/arm1/reset', timeout=10)
    assert res is not None and res.success
    assert tn.spin_until(lambda: abs(_tendons(js['arm1'].last)[0]) < 1e-9, 10)
    for p in procs.values():
        assert p.alive(), p.output()


def test_every_topic_and_service_of_every_node_resolves_under_the_namespace(request, tmp_path):
    ckpt = shipped_checkpoint() or small_checkpoint()
    overrides = {
        'sim_node': {'marker_rate_hz': 0.0},
        'stiffness_scheduler': {},
        'policy_node': {'checkpoint': str(ckpt)},
        'episode_recorder': {'output_dir': str(tmp_path), 'auto_start': False},
    }
    assert set(overrides) == set(NODES)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=module_domain_id(request))
    nodes = []
    try:
        for name in NODES:
            nodes.append(node_class(name)(namespace='/arm1', context=ctx,
                                          parameter_overrides=param_overrides(overrides[name])))
        for nd in nodes:
            assert nd.get_fully_qualified_name() == f'/arm1/{nd.get_name()}'
            names = [p.topic_name for p in nd.publishers] + \
                [s.topic_name for s in nd.subscriptions] + \
                [nd.resolve_service_name(s.srv_name) for s in nd.services]
            assert len(names) > 5
            # /parameter_events is ROS-wide by design (rclpy's own publisher)
            outside = [n for n in names if not n.startswith('/arm1/')
                       and n != '/parameter_events']
            assert not outside, f'{nd.get_name()}: {outside} not under /arm1'
        rec = nodes[NODES.index('episode_recorder')]
        assert all(t.startswith('/arm1/') for t in rec.topics), rec.topics
    finally:
        for nd in nodes:
            nd.destroy_node()
        rclpy.try_shutdown(context=ctx)
