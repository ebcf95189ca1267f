"""Parameters declared once, and parameter services no client can kill.

Each node's parameters are declared once, in config/params/<node>.yaml.

Pure part: the schema reader against generate_parameter_library's rules (bounds, sizes, types,
coercion of what ``ros2 param set`` delivers). ROS part: the four nodes as real processes, sent
malformed ``SetParameters`` / ``SetParametersAtomically`` requests (an unknown parameter type,
42) and valid array values (``array.array`` on the node side, as from ``ros2 param set``).
"""
from __future__ import annotations

import array
import math

import pytest
import yaml
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import (
    DescribeParameters,
    ListParameters,
    SetParameters,
    SetParametersAtomically,
)

from origami_ros.node_support.parameter_schema import (
    ParamError,
    ParamSchema,
    is_valid_ros_name,
    load_schema,
)
from origami_ros.nodes import NODES
from origami_ros.sim.thermal import ThermalParams

from ros_helpers import shipped_checkpoint, small_checkpoint


def _schema(text: str) -> ParamSchema:
    return ParamSchema.from_mapping(yaml.safe_load(text))


# ------------------------------------------------------------------------------------------
# the schema, without ROS
# ------------------------------------------------------------------------------------------

def test_every_node_has_a_schema_with_described_parameters():
    for node in NODES:
        s = load_schema(node)
        assert s.node == node and len(s.defs) >= 5
        for d in s:
            assert len(d.description) > 10, (node, d.name)
            assert d.check(d.default) is None
        p = s.defaults()
        assert p.warn_period == 2.0 and isinstance(p.warn_period, float)


def test_default_from_reads_the_config_file():
    th = ThermalParams.from_config()
    p = load_schema('sim_node').defaults()
    assert (p.tau, p.ambient, p.setpoint_min, p.setpoint_max) == \
        (th.tau, th.ambient, th.setpoint_min, th.setpoint_max)


def test_bounds_and_types_with_what_ros2_param_set_delivers():
    s = _schema("""
n:
  rate:
    {type: double, default_value: 5.0, description: a rate, validation: {bounds<>: [1.0, 10.0]}}
  goal:
    type: double_array
    default_value: []
    description: a goal
    validation: {origami_ros::empty_or_fixed_size: [3], element_bounds<>: [-1.0, 1.0]}
  k: {type: int, default_value: 2, description: a count, validation: {gt_eq<>: [0]}}
""")
    rate, goal, k = s.defs['rate'], s.defs['goal'], s.defs['k']
    assert rate.check(3) is None and rate.coerce(3) == 3.0           # int for a double
    assert 'rate = 0.5 refused: must be a double in [1.0, 10.0]' == rate.check(0.5)
    assert 'not finite' in rate.check(math.nan)
    assert 'got str' in rate.check('fast') and 'got bool' in rate.check(True)
    # arrays arrive as array.array('d') (or 'q' for integers) from the parameter service
    assert goal.check(array.array('d', [-0.05, 0.0, 0.05])) is None
    assert goal.coerce(array.array('q', [0, 0, 1])) == [0.0, 0.0, 1.0]
    assert goal.check([]) is None
    why = goal.check(array.array('d', [0.0, 0.0, 2.0]))
    assert why.startswith('goal = [0.0, 0.0, 2.0] refused') and 'each in [-1.0, 1.0]' in why
    assert 'got array' not in why
    assert 'need 3 values or none, got 2' in goal.check([0.0, 0.0])
    assert 'contains NaN' in goal.check([0.0, math.nan, 0.0])
    assert k.check(-1) is not None and k.check(0) is None and 'got float' in k.check(1.5)
    p = s.typed({'goal': array.array('d', [0.1, 0.2, 0.3]), 'rate': 2})
    assert p.goal == [0.1, 0.2, 0.3] and p.rate == 2.0 and isinstance(p.rate, float)
    assert p.k == 2


@pytest.mark.parametrize('text, what', [
    ('n: {x: {type: float, default_value: 1.0}}', 'unknown type'),
    ('n: {x: {type: double, default_value: 1.0, validation: {bounds: [0, 1]}}}',
     'unknown validator'),
    ('n: {x: {type: double, default_value: 5.0, validation: {bounds<>: [0.0, 1.0]}}}',
     'default'),
    ('n: {x: {type: double}}', 'no default_value'),
    ('n: {x: {type: double, default_value: 1.0, colour: red}}', 'unknown key'),
])
def test_malformed_schema_is_refused_by_name(text, what):
    with pytest.raises(ParamError, match=what):
        _schema(text)


@pytest.mark.parametrize('name, ok', [('tip_pose', True), ('/tip_pose', True), ('~/restart', True),
                                      ('arm1/tip_pose', True), ('/tip pose', False),
                                      ('tip_pose/', False), ('1tip', False), ('a//b', False)])
def test_topic_names(name, ok):
    assert is_valid_ros_name(name) is ok


# ------------------------------------------------------------------------------------------
# the nodes, through their parameter services
# ------------------------------------------------------------------------------------------

@pytest.fixture(scope='module')
def nodes(module_process, test_node, tmp_path_factory):
    ckpt = shipped_checkpoint() or small_checkpoint()
    params = {
        'sim_node': {'marker_rate_hz': 0.0},
        'stiffness_scheduler': {},
        'policy_node': {'checkpoint': str(ckpt)},
        'episode_recorder': {'output_dir': str(tmp_path_factory.mktemp('eps')),
                             'auto_start': False},
    }
    procs = {n: module_process(f'origami_ros.nodes.{n}', params=params[n]) for n in NODES}
    for n, p in procs.items():
        # a node's services are advertised before it spins (policy_node loads its checkpoint
        # first): it is up once one of them answers, not once it is advertised
        ok = test_node.call(ListParameters, f'/{n}/list_parameters', timeout=90) is not None
        assert ok, f'{n} did not come up:\n{p.output()}'
    return procs


def _malformed(name: str, type_id: int = 42):
    return ParameterMsg(name=name, value=ParameterValue(type=type_id))


@pytest.mark.parametrize('node', NODES)
def test_malformed_parameter_request_is_refused_and_the_node_lives(nodes, test_node, node):
    tn = test_node
    req = SetParameters.Request(parameters=[_malformed('warn_period'), _malformed('nope', 200)])
    res = tn.call(SetParameters, f'/{node}/set_parameters', req)
    assert res is not None, nodes[node].output()
    assert [r.successful for r in res.results] == [False, False]
    assert 'type 42 is not a valid' in res.results[0].reason
    req = SetParametersAtomically.Request(parameters=[_malformed('warn_period')])
    res = tn.call(SetParametersAtomically, f'/{node}/set_parameters_atomically', req)
    assert res is not None and not res.result.successful
    # still alive and answering: a valid change is applied (an int for a double)
    r = tn.set_parameters(node, {'warn_period': 3})
    assert r is not None and r[0].successful, r
    assert tn.get_parameters(node, ['warn_period']) == {'warn_period': 3.0}
    assert nodes[node].alive(), nodes[node].output()
    assert 'Traceback' not in nodes[node].output()


def test_array_parameters_can_be_set_at_run_time(nodes, test_node):
    tn = test_node
    r = tn.set_parameters('policy_node', {'goal': [-0.05, 0.0, 0.05]})
    assert r[0].successful, r[0].reason
    assert tn.get_parameters('policy_node', ['goal'])['goal'] == pytest.approx([-0.05, 0.0, 0.05])
    r = tn.set_parameters('policy_node', {'goal': [-0.05, 0.0, 5.0]})
    assert not r[0].successful and 'each in [-1.0, 1.0]' in r[0].reason, r[0].reason
    r = tn.set_parameters('stiffness_scheduler', {'target_stiffness': [1.0]})
    assert r[0].successful, r[0].reason
    r = tn.set_parameters('stiffness_scheduler', {'target_stiffness': [2]})    # int array
    assert r[0].successful, r[0].reason
    assert tn.get_parameters('stiffness_scheduler', ['target_stiffness']) == \
        {'target_stiffness': [2.0]}
    r = tn.set_parameters('stiffness_scheduler', {'target_stiffness': [1.0, 1.0]})
    assert not r[0].successful and 'need 1 or 3*n_modules = 15 values' in r[0].reason
    r = tn.set_parameters('stiffness_scheduler', {'target_stiffness': [9.0]})
    assert not r[0].successful and '[0.4, 2.5]' in r[0].reason
    for p in nodes.values():
        assert p.alive(), p.output()


def test_descriptors_carry_type_range_and_read_only(nodes, test_node):
    res = test_node.call(DescribeParameters, '/sim_node/describe_parameters',
                         DescribeParameters.Request(names=['rate_hz', 'n_modules', 'task']))
    rate, n, task = res.descriptors
    assert rate.type == ParameterType.PARAMETER_DOUBLE and not rate.read_only
    assert (rate.floating_point_range[0].from_value, rate.floating_point_range[0].to_value) == \
        (1.0, 1000.0)
    assert n.read_only and n.integer_range[0].to_value == 20
    assert 'Hz' in rate.description and task.type == ParameterType.PARAMETER_STRING
