"""The arm contract against every backend, and every fault through the real processes.

One module, one set of processes: ``sim_node`` (namespace ``/sim``), ``mock_arm`` (``/mock``),
``hardware_node`` on ``device_emulators`` (``/emu``: the hardware backend's real drivers on the
pty emulators; ``hardware`` is the same node on other ports) and one ``episode_recorder``
recording all three. The same checks run on each (``docs/arm_contract.md``): the topic graph
(names, types, QoS), the messages (frames, sizes, finite values, the diagnostics' status names),
and the schemas written to the recording. Then each fault of the spec's table is injected into
the emulators while the test commands the heated arm, as a policy would: it must show on
``/emu/arm_fault`` and as an ERROR naming it on ``/emu/diagnostics``, leave every process alive,
and clear (``~/clear_fault``) to a healthy arm.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.qos import DurabilityPolicy
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from origami_ros.cli.backends import _merge
from origami_ros.hardware.diagnostics import status_names
from origami_ros.hardware.faults import FAULTS
from origami_ros.locate import config_dir
from origami_ros.nodes.arm_common import ARM_PUBLISHES, ARM_SERVICES, ARM_SUBSCRIBES
from origami_ros.nodes.common import QOS_LATCHED

from ros_helpers import all_finite, float_array

NS = {'sim': '/sim', 'mock': '/mock', 'emulated': '/emu'}
NODE = {'sim': 'sim_node', 'mock': 'mock_arm', 'emulated': 'hardware_node'}


@pytest.fixture(scope='module')
def stack(module_process, test_node, tmp_path_factory):
    tmp = tmp_path_factory.mktemp('backends')
    emu = yaml.safe_load((config_dir() / 'bringup.yaml').read_text())['bringup']['emulated']
    hw = _merge(yaml.safe_load((config_dir() / 'hardware.yaml').read_text()), emu['hardware'])
    (tmp / 'hardware.yaml').write_text(yaml.safe_dump(hw))
    bench = tmp / 'bench'
    rec_dir = tmp / 'rec'
    procs = {
        'sim': module_process('origami_ros.nodes.sim_node', params={'tau': 0.1},
                              remap={'__ns': NS['sim']}),
        'mock': module_process('origami_ros.nodes.mock_arm', remap={'__ns': NS['mock']}),
        'devices': module_process('origami_ros.nodes.device_emulators',
                                  params={'directory': str(bench), 'tau': 0.1,
                                          'hardware_config': str(tmp / 'hardware.yaml')},
                                  remap={'__ns': NS['emulated']}),
    }
    deadline = time.monotonic() + 120
    while not (bench / 'heater_board').exists() and time.monotonic() < deadline:
        assert procs['devices'].alive(), procs['devices'].output()
        time.sleep(0.1)
    procs['emulated'] = module_process(
        'origami_ros.nodes.hardware_node',
        params={'arm_config': str(config_dir() / 'arm' / 'nominal.yaml'),
                'hardware_config': str(tmp / 'hardware.yaml'),
                'servo_port': str(bench / 'servo_bus'), 'heater_port': str(bench / 'heater_board'),
                'marker_rate_hz': 2.0}, remap={'__ns': NS['emulated']})
    topics = [f'{ns}/{t}' for ns in NS.values() for t in ARM_PUBLISHES if t != 'markers']
    procs['recorder'] = module_process('origami_ros.nodes.episode_recorder',
                                       params={'topics': topics, 'output_dir': str(rec_dir),
                                               'auto_start': True, 'scene': False,
                                               'episode_done_topic': ''})
    joint = {b: test_node.collect(JointState, f'{NS[b]}/joint_states') for b in NS}
    ok = test_node.spin_until(lambda: all(len(joint[b]) > 0 for b in NS), timeout=150)
    assert ok, {b: procs[b].output()[-2000:] for b in NS if len(joint[b]) == 0}
    yield {'procs': procs, 'rec_dir': rec_dir, 'joint': joint}


def _types(pairs):
    return dict(pairs)


@pytest.mark.parametrize('backend', list(NS))
def test_same_contract_on_every_backend(stack, test_node, backend):
    node, ns = test_node.node, NS[backend]
    pubs = _types(node.get_publisher_names_and_types_by_node(NODE[backend], ns))
    subs = _types(node.get_subscriber_names_and_types_by_node(NODE[backend], ns))
    srvs = _types(node.get_service_names_and_types_by_node(NODE[backend], ns))
    for t, ty in ARM_PUBLISHES.items():
        assert pubs.get(f'{ns}/{t}') == [ty], (t, pubs)
        info = node.get_publishers_info_by_topic(f'{ns}/{t}')
        assert info, t
        want = DurabilityPolicy.TRANSIENT_LOCAL if t == 'arm_fault' else DurabilityPolicy.VOLATILE
        assert all(i.qos_profile.durability == want for i in info), t
    for t, ty in ARM_SUBSCRIBES.items():
        assert subs.get(f'{ns}/{t}') == [ty], (t, subs)
    for s, ty in ARM_SERVICES.items():
        assert srvs.get(f'{ns}/{s}') == [ty]
    # the published arm topics are the contract's (plus ROS's own, and the simulator's
    # task scene, which only a backend with a task model has)
    own = {k for k in pubs if k.startswith(f'{ns}/') and not k.endswith(('rosout',
                                                                         'parameter_events'))}
    assert own - {f'{ns}/scene'} == {f'{ns}/{t}' for t in ARM_PUBLISHES}

    # the messages: frames, sizes and names alike, nothing non-finite
    got = {'tip': test_node.collect(PoseStamped, f'{ns}/tip_pose'),
           'plates': test_node.collect(PoseArray, f'{ns}/plate_poses'),
           'temp': test_node.collect(Float64MultiArray, f'{ns}/vsj_temperature'),
           'diag': test_node.collect(DiagnosticArray, f'{ns}/diagnostics'),
           'src': test_node.collect(String, f'{ns}/tip_source'),
           'fault': test_node.collect(String, f'{ns}/arm_fault', qos=QOS_LATCHED)}
    assert test_node.spin_until(lambda: all(len(c) for c in got.values()), timeout=20), \
        {k: len(c) for k, c in got.items()}
    js = stack['joint'][backend].last
    assert js.header.frame_id == 'base_link' and got['tip'].last.header.frame_id == 'base_link'
    assert set(js.name) == set(stack['joint']['sim'].last.name)
    assert len(got['plates'].last.poses) == 6 and len(got['temp'].last.data) == 15
    assert all_finite(js) and all_finite(got['tip'].last)
    assert [s.name for s in got['diag'].last.status] == status_names(5)
    assert got['src'].last.data in ('model', 'tracker', 'command')
    assert got['fault'].last.data == ''


def _recorder_subscribed(node, topics):
    """Whether the recorder has discovered and subscribed to every one of ``topics``."""
    return all(any(i.node_name == 'episode_recorder'
                   for i in node.get_subscriptions_info_by_topic(t)) for t in topics)


def test_same_recorded_schemas_on_every_backend(stack, test_node):
    # the recorder discovers its topics on a timer: on a loaded machine some arm topics are
    # subscribed seconds after the others, so wait for every subscription, then for messages
    topics = [f'{ns}/{t}' for ns in NS.values() for t in ARM_PUBLISHES if t != 'markers']
    assert test_node.spin_until(lambda: _recorder_subscribed(test_node.node, topics),
                                timeout=60), \
        [t for t in topics if not _recorder_subscribed(test_node.node, [t])]
    test_node.spin_for(2.0)
    rec = stack['procs']['recorder']
    rec.stop()
    files = sorted(Path(stack['rec_dir']).glob('*.mcap'))
    assert files, rec.output()
    schemas: dict[str, dict[str, str]] = {b: {} for b in NS}
    with AnyReader(files) as r:
        counts = {c.topic: c.msgcount for c in r.connections}
        for c in r.connections:
            for b, ns in NS.items():
                if c.topic.startswith(ns + '/'):
                    schemas[b][c.topic[len(ns) + 1:]] = (c.msgtype, c.msgdef.data)
    want = {t for t in ARM_PUBLISHES if t != 'markers'}
    for b in NS:
        assert set(schemas[b]) == want, (b, schemas[b].keys())
        assert schemas[b] == schemas['sim'], b
    assert all(counts[f'{NS[b]}/joint_states'] > 0 for b in NS)


def _set_param(test_node, node: str, name: str, value: bool):
    req = SetParameters.Request()
    req.parameters = [Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_BOOL,
                                                                bool_value=value))]
    return test_node.call(SetParameters, f'{node}/set_parameters', req)


@pytest.fixture(scope='module')
def emulated(stack, test_node):
    ns = NS['emulated']
    io = {'inject': test_node.publisher(String, f'{ns}/emulator/inject'),
          'cmd': test_node.publisher(Float64MultiArray, f'{ns}/tendon_command'),
          'heat': test_node.publisher(Float64MultiArray, f'{ns}/vsj_heater_setpoints'),
          'fault': test_node.collect(String, f'{ns}/arm_fault', qos=QOS_LATCHED),
          'src': test_node.collect(String, f'{ns}/tip_source'),
          'diag': test_node.collect(DiagnosticArray, f'{ns}/diagnostics'),
          'injected': test_node.collect(String, f'{ns}/emulator/injected', qos=QOS_LATCHED)}
    assert test_node.wait_for_subscriber(f'{ns}/emulator/inject', timeout=30)
    return io


def _safety(diag):
    for s in reversed(diag.last.status):
        if s.name == 'arm: safety':
            return s


@pytest.mark.parametrize('spec', FAULTS, ids=[f.name for f in FAULTS])
def test_fault_in_the_real_processes(stack, test_node, emulated, spec):
    ns, io, procs = NS['emulated'], emulated, stack['procs']
    hw = f'{ns}/hardware_node'
    _set_param(test_node, hw, 'tracker_required', spec.name == 'tracker_dropout_required')
    # a homed (a cleared servo fault homes again), heated, loaded arm, commanded as by a policy

    def homed():
        bus = [st for st in io['diag'].last.status if st.name == 'arm: servo bus'][0]
        return {kv.key: kv.value for kv in bus.values}.get('homed') == 'true'
    assert test_node.spin_until(lambda: len(io['diag']) and homed(), timeout=60)
    io['heat'].publish(float_array([75.0] * 15))
    for d in (1.0, 2.0, 3.0):
        io['cmd'].publish(float_array([d * 1e-3, 0.0, 0.0]))
        test_node.spin_for(0.2)
    assert io['fault'].last.data == '', io['fault'].last.data
    io['inject'].publish(String(data=spec.name))
    t0 = time.monotonic()
    try:
        _fault_checks(test_node, io, procs, spec, ns, hw, t0)
    except BaseException:
        # best effort, so that one failed case does not leave the next one with a latched
        # fault (the module's processes are shared): repair, clear, wait for healthy
        test_node.call(Trigger, f'{ns}/emulator/repair', timeout=10)
        end = time.monotonic() + 40
        while time.monotonic() < end and io['fault'].last.data != '':
            test_node.spin_for(0.5)          # a clear is refused while a tracker is stale
            test_node.call(Trigger, f'{hw}/clear_fault', timeout=10)
            test_node.spin_until(lambda: io['fault'].last.data == '', timeout=2)
        raise


def _fault_checks(test_node, io, procs, spec, ns, hw, t0):
    if not spec.safe_state:
        assert test_node.spin_until(lambda: io['src'].last.data == 'model', timeout=10)
        test_node.spin_for(0.3)
        assert io['fault'].last.data == ''          # a WARN only: the model took over
        tr = [s for s in io['diag'].last.status if s.name == 'arm: tracker'][0]
        assert tr.level == b'\x01', tr
    else:
        assert test_node.spin_until(lambda: io['fault'].last.data.startswith(spec.name),
                                    timeout=15), (io['fault'].last.data,
                                                  procs['emulated'].output()[-1500:])
        assert test_node.spin_until(lambda: _safety(io['diag']).level == b'\x02' and
                                    {kv.key: kv.value for kv in
                                     _safety(io['diag']).values}.get('safe_state') == 'true',
                                    timeout=10)
        vals = {kv.key: kv.value for kv in _safety(io['diag']).values}
        assert vals['fault'] == spec.name
        if spec.comm:
            assert float(vals['safe_state_s']) <= 0.1, vals
    # the emulator's injection report is another topic than /arm_fault: it may come later
    assert test_node.spin_until(
        lambda: json.loads(io['injected'].last.data)['fault'] == spec.name, timeout=5), \
        io['injected'].last.data
    # every arm process alive (the recorder was stopped on purpose by the schema test)
    dead = [n for n, p in procs.items() if n != 'recorder' and not p.alive()]
    assert not dead, dead
    # repaired and cleared: healthy again
    assert test_node.call(Trigger, f'{ns}/emulator/repair').success
    test_node.spin_for(0.3)
    if spec.safe_state:
        res = test_node.call(Trigger, f'{hw}/clear_fault', timeout=30)
        assert res.success, res.message
    assert test_node.spin_until(lambda: io['fault'].last.data == '' and
                                _safety(io['diag']).level == b'\x00', timeout=40)
    assert time.monotonic() - t0 < 90
