"""origami-bringup (make demo): four nodes in one process, an episode, a recording, a verdict.

Runs with the small test checkpoint (which does not reach the goal: exit status 1) unless the
shipped checkpoint is there (then the episode must succeed: exit status 0). The run has
``--live``: a Foxglove protocol client (``test_live_view.FoxgloveClient``) watches it while it
runs, in the namespace ``arm1``; the scene it receives and the recording's scene show recorded
tip poses.
"""
import json
import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import yaml

from origami_ros.cli import bringup, bringup_config
from origami_ros.envs.tasks import load_task
from origami_ros.nodes import check_cross_node, params_by_node

from foxglove_client import FoxgloveClient, connect_live
from ros_helpers import (
    REPO,
    domain_id_for,
    read_bag,
    ros_env,
    shipped_checkpoint,
    small_checkpoint,
)


def test_bringup_runs_one_recorded_episode(tmp_path):
    shipped = shipped_checkpoint()
    ckpt = shipped or small_checkpoint()
    proc = subprocess.Popen([sys.executable, '-m', 'origami_ros.cli.bringup', '--checkpoint',
                             str(ckpt), '--out', str(tmp_path), '--policy-rate', '20',
                             '--timeout', '150', '--namespace', 'arm1', '--live', '--port', '0'],
                            env=ros_env(domain_id_for(__name__)), cwd=str(REPO),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err: list[str] = []
    port: list[int] = []
    watched: dict = {}

    def read_stderr():
        for line in proc.stderr:
            err.append(line)
            m = re.search(r'Foxglove WebSocket server on ws://127\.0\.0\.1:(\d+)', line)
            if m:
                port.append(int(m.group(1)))

    def watch():
        while not port and proc.poll() is None:
            time.sleep(0.1)
        if port:
            with connect_live(port[0]) as ws:
                c = FoxgloveClient(ws)
                c.read_control(lambda: '/arm1/viz/scene' in c.channels, timeout=30)
                c.subscribe(['/arm1/viz/scene'])
                watched.update(c.messages(8.0))
    out: list[str] = []

    def read_stdout():
        out.append(proc.stdout.read())

    # stdout and stderr each have exactly one reader (communicate() beside the stderr thread
    # would race it for lines, the server's port line among them)
    threads = [threading.Thread(target=f, daemon=True) for f in (read_stderr, watch, read_stdout)]
    for t in threads:
        t.start()
    proc.wait(timeout=200)
    for t in threads:
        t.join(30)
    r = subprocess.CompletedProcess(proc.args, proc.returncode, ''.join(out), ''.join(err))
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert r.returncode == res['exit_code'] and r.returncode in (0, 1), r.stderr[-3000:]
    # an episode ends on arrival (docs/goals.md), after 100 steps, or on a collision
    assert res['steps'] == 100 or res['done_reason'] in ('collision', 'arrived'), res
    assert res['done_reason'] != 'arrived' or (res['success'] and res['steps'] < 100), res
    assert res['success'] == (res['final_distance_mm'] < 3.0 and not res['collided'])
    assert (r.returncode == 0) == res['success']
    # compile (or cache load) time is reported apart from the joints' heating, which with the
    # demo's 0.1 s heater lag and 1 s settle time takes seconds, not minutes
    assert res['compile_s'] >= 0.0 and 1.0 <= res['heating_s'] < 30.0, res
    msgs, types, counts = read_bag(res['recording'])
    # --namespace arm1: every node and topic under /arm1 (the recorder's names are relative)
    assert set(types) >= {'/arm1/tip_pose', '/arm1/joint_states', '/arm1/tendon_command',
                          '/arm1/vsj_stiffness', '/arm1/collision', '/arm1/stiffness_ready'}
    # and how the stiffness was set: the heaters' setpoints and temperatures
    assert counts.get('/arm1/vsj_heater_setpoints', 0) >= 1, counts
    assert counts.get('/arm1/vsj_temperature', 0) >= 10, counts
    assert not any(t.startswith('/tip_pose') for t in types)
    assert counts['/arm1/tendon_command'] == res['steps']
    assert [m.data for _, m in msgs['/arm1/stiffness_ready']][-1] is True
    p = msgs['/arm1/tip_pose'][-1][1].pose.position
    d = np.linalg.norm(np.array([p.x, p.y, p.z]) * 1e3 - np.array(res['goal_mm']))
    assert abs(d - res['final_distance_mm']) < 1e-2
    assert abs(res['final_distance_live_mm'] - res['final_distance_mm']) < 1e-2
    # --live: the view served the arm in its namespace while it ran, and the recording holds
    # the same scene (with the task's obstacles) for replays
    recorded = {(m.pose.position.x, m.pose.position.y, m.pose.position.z)
                for _, m in msgs['/arm1/tip_pose']}
    live = watched.get('/arm1/viz/scene', [])
    assert len(live) >= 10, (port, r.stderr[-2000:])
    for _, sc in msgs['/arm1/viz/scene']:
        ents = {e.id: e for e in sc.entities}
        p = ents['tip'].spheres[0].pose.position
        assert (p.x, p.y, p.z) in recorded
    assert 'obstacles' in ents and 'goal' in ents
    if shipped is not None:
        assert r.returncode == 0, res


def test_bringup_refuses_a_missing_checkpoint(tmp_path):
    res = bringup.run(checkpoint=str(tmp_path / 'none'), out=str(tmp_path))
    assert res['exit_code'] == 2 and 'does not exist' in res['error']


def test_the_shipped_node_parameters_pass_the_cross_node_check():
    """config/nodes.yaml: sim_node's guard (5 mm) admits the policy's steps (every task's 5 mm)."""
    params = params_by_node(yaml.safe_load((REPO / 'config' / 'nodes.yaml').read_text()))
    assert params['sim_node']['max_command_step'] == pytest.approx(0.005)
    for name in yaml.safe_load((REPO / 'config' / 'tasks.yaml').read_text())['tasks']:
        assert check_cross_node(params, load_task(name, 5).action_max_mm) == ''
    assert bringup.node_parameters(overrides=False) == params


@pytest.mark.parametrize('sim, policy, action_max, refused', [
    ({'max_command_step': 0.004}, {}, 5.0, True),               # below the task's 5 mm
    ({'max_command_step': 0.004}, {'step_limit': 0.003}, 5.0, False),
    # the step limit in effect is at most the task's action_max: 2 mm here
    ({'max_command_step': 0.004}, {'step_limit': 0.0045}, 2.0, False),
    ({'max_command_step': 0.004}, {'step_limit': 0.0045}, 5.0, True),
    ({'max_command_step': 0.005}, {}, 5.0, False),              # equal is enough
    ({'max_command_step': 0.0}, {'step_limit': 0.05}, 5.0, False),  # 0: no guard at all
    ({}, {}, 5.0, False),                                       # the defaults: no guard
    ({'max_command_step': 0.004}, {}, 3.0, False),
])
def test_cross_node_check(sim, policy, action_max, refused):
    why = check_cross_node({'sim_node': sim, 'policy_node': policy}, action_max)
    assert bool(why) == refused, why
    if refused:
        assert 'max_command_step' in why and 'step_limit' in why and 'at least' in why


def test_bringup_refuses_a_sim_guard_below_the_policy_step(monkeypatch, tmp_path):
    """Refused before any node starts (exit 2), naming both parameters; the any-goal flow too."""
    res = bringup.run(checkpoint=str(REPO / 'checkpoints' / 'one_obstacle' / 'coopt'),
                      out=str(tmp_path), extra={'sim_node': {'max_command_step': 0.004}})
    assert res['exit_code'] == 2, res
    assert 'max_command_step = 0.004 m' in res['error'] and '0.005' in res['error'], res
    params = bringup.node_parameters()
    params['sim_node']['max_command_step'] = 0.002
    # (the parameters both runs start from: cli/bringup_config.py)
    monkeypatch.setattr(bringup_config, 'node_parameters', lambda: params)
    res = bringup.run_goals([np.array([-50.0, 0.0, 50.0])],
                            checkpoint=str(REPO / 'checkpoints' / 'one_obstacle' / 'any_goal'),
                            out=str(tmp_path))
    assert res['exit_code'] == 2 and 'max_command_step = 0.002 m' in res['error'], res
