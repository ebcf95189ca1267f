"""Faults a ROS user causes, and a clean start (issue 23), through real node processes.

* ``policy_node``: one ready line, no warning on a normal start (no arm yet), the shipped policy
  run by its numpy export (no torch library mapped into the process);
* safety-relevant parameters refused outside their meaningful range (``step_limit`` 0, 1 m,
  2 cm), ``d_max`` read-only, ``set_parameters_atomically`` all or
  nothing;
* ``episode_recorder``: a ``topic_types`` entry naming no message type, and an ``output_dir``
  that cannot be created (even for root), refused when set.
"""
from __future__ import annotations

from pathlib import Path

import pytest
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.parameter import Parameter

from origami_ros.locate import default_checkpoint

POLICY = 'origami_ros.nodes.policy_node'
REC = 'origami_ros.nodes.episode_recorder'


@pytest.fixture(scope='module')
def pol(module_process, test_node):
    ck = default_checkpoint('one_obstacle', 'coopt')
    assert ck is not None
    p = module_process(POLICY, params={'checkpoint': str(ck)})
    assert p.wait_for_output('; ready', 90, test_node.executor), p.output()
    test_node.spin_for(1.5)        # a normal start: no arm is there yet for a while
    return p


def test_policy_node_starts_with_one_ready_line_no_warning_and_no_torch(pol):
    out = pol.output()
    lines = [x for x in out.splitlines() if x.strip()]
    assert sum(x.rstrip().endswith('; ready') for x in lines) == 1, out
    assert not [x for x in lines if '[WARN]' in x or '[ERROR]' in x], out
    assert 'policy numpy' in out
    maps = Path(f'/proc/{pol.pid}/maps').read_text()
    assert 'libtorch' not in maps and '/torch/' not in maps


@pytest.mark.parametrize('value, words', [(0.0, 'step_limit = 0.0 refused'),
                                          (1.0, 'step_limit = 1.0 refused'),
                                          (0.02, 'step_limit = 0.02 refused')])
def test_step_limit_outside_its_meaningful_range_is_refused(pol, test_node, value, words):
    r = test_node.set_parameters('policy_node', {'step_limit': value})
    assert r is not None and not r[0].successful and words in r[0].reason, r
    assert test_node.get_parameters('policy_node', ['step_limit']) == {'step_limit': 0.005}


def test_d_max_is_read_only(pol, test_node):
    r = test_node.set_parameters('policy_node', {'d_max': 0.03})
    assert not r[0].successful and 'd_max is read-only' in r[0].reason, r
    assert test_node.get_parameters('policy_node', ['d_max']) == {'d_max': 0.0}


def test_set_parameters_atomically_is_all_or_nothing(pol, test_node):
    tn = test_node

    def atomic(**values):
        req = SetParametersAtomically.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
        res = tn.call(SetParametersAtomically, '/policy_node/set_parameters_atomically', req)
        assert res is not None
        return res.result

    for bad in ({'rate_hz': 5.0, 'step_limit': 1.0}, {'rate_hz': 5.0, 'resync_tolerance': 0.5},
                {'rate_hz': 5.0, 'd_max': 0.05}, {'rate_hz': 5.0, 'input_timeout': 3600.0}):
        r = atomic(**bad)
        assert not r.successful, bad
        assert tn.get_parameters('policy_node', ['rate_hz']) == {'rate_hz': 10.0}, bad
    r = atomic(rate_hz=5.0, step_limit=0.004)
    assert r.successful, r.reason
    assert tn.get_parameters('policy_node', ['rate_hz', 'step_limit']) == \
        {'rate_hz': 5.0, 'step_limit': 0.004}
    assert pol.alive()


def test_recorder_refuses_nonsense_topic_types_and_an_uncreatable_output_dir(
        node_process, test_node, tmp_path):
    tn = test_node
    rec = node_process(REC, params={'output_dir': str(tmp_path), 'auto_start': False,
                                    'scene': False}, remap={'__node': 'recorder_params'})
    assert rec.wait_for_output('; ready', 60, tn.executor), rec.output()
    for entries, words in ((['relative=std_msgs/msg/NoSuchType'], 'not found'),
                           (['relative=…'], 'bad message type'),
                           (['tip_pose'], 'expected "topic=pkg/msg/Type"')):
        r = tn.set_parameters('recorder_params', {'topic_types': entries})
        assert r is not None and not r[0].successful and words in r[0].reason, (entries, r)
    r = tn.set_parameters('recorder_params', {'topic_types': ['relative=std_msgs/msg/Bool']})
    assert r[0].successful, r[0].reason
    # /proc refuses new directories even to root (whom os.access lets write anywhere)
    r = tn.set_parameters('recorder_params', {'output_dir': '/proc/origami_episodes'})
    assert not r[0].successful and 'output_dir' in r[0].reason, r
    assert tn.get_parameters('recorder_params', ['output_dir']) == {'output_dir': str(tmp_path)}
    assert rec.stop() == 0 and 'Traceback' not in rec.output()


def test_ctrl_c_while_bringup_goals_plans(tmp_path):
    """SIGINT while the planner runs: no traceback, the summary line, exit status 130.

    An impatient user: a second Ctrl-C and a SIGTERM (a terminal closing) follow during the
    teardown; they must not cut it short.
    """
    import signal  # noqa: PLC0415
    import subprocess  # noqa: PLC0415
    import sys  # noqa: PLC0415
    import time  # noqa: PLC0415

    from ros_helpers import domain_id_for, ros_env  # noqa: PLC0415
    err = tmp_path / 'stderr.txt'
    with open(err, 'w') as f:
        p = subprocess.Popen([sys.executable, '-m', 'origami_ros.cli.bringup', '--goals',
                              '-45,5,55;-50,0,50', '--out', str(tmp_path)],
                             stdout=subprocess.PIPE, stderr=f, text=True,
                             env=ros_env(domain_id_for('test_ctrl_c_bringup')))
        deadline = time.monotonic() + 120
        while 'planning a design' not in err.read_text() and time.monotonic() < deadline:
            assert p.poll() is None, err.read_text()[-3000:]
            time.sleep(0.1)
        assert 'planning a design' in err.read_text(), err.read_text()[-3000:]
        p.send_signal(signal.SIGINT)
        time.sleep(0.3)
        p.send_signal(signal.SIGINT)
        time.sleep(0.3)
        p.send_signal(signal.SIGTERM)
        out, _ = p.communicate(timeout=60)
    text = err.read_text()
    assert p.returncode == 130, (p.returncode, text[-3000:])
    assert 'Traceback' not in text, text[-3000:]
    summary = __import__('json').loads(out.strip().splitlines()[-1])['summary']
    assert summary['exit_code'] == 130 and summary['error'] == 'interrupted'
    assert summary['interrupted_at_goal'] == 1 and summary['goals'] == 2
