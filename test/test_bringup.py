"""origami-bringup (make demo): four nodes in one process, one episode, a recording, a JSON verdict.

Runs with the small test checkpoint (which does not reach the goal: exit status 1) unless the
shipped checkpoint is there (then the episode must succeed: exit status 0).
"""
import json
import subprocess
import sys

import numpy as np

from origami_ros.cli import bringup
from ros_helpers import REPO, domain_id_for, ros_env
from ros_helpers2 import read_bag, shipped_checkpoint, small_checkpoint


def test_bringup_runs_one_recorded_episode(tmp_path):
    shipped = shipped_checkpoint()
    ckpt = shipped or small_checkpoint()
    r = subprocess.run([sys.executable, '-m', 'origami_ros.cli.bringup', '--checkpoint',
                        str(ckpt), '--out', str(tmp_path), '--policy-rate', '20',
                        '--timeout', '150', '--namespace', 'arm1'],
                       env=ros_env(domain_id_for(__name__)), cwd=str(REPO),
                       capture_output=True, text=True, timeout=200)
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert r.returncode == res['exit_code'] and r.returncode in (0, 1), r.stderr[-3000:]
    assert res['steps'] == 100 or res['done_reason'] == 'collision'
    assert res['success'] == (res['final_distance_mm'] < 3.0 and not res['collided'])
    assert (r.returncode == 0) == res['success']
    msgs, types, counts = read_bag(res['recording'])
    # --namespace arm1: every node and topic under /arm1 (the recorder's names are relative)
    assert set(types) >= {'/arm1/tip_pose', '/arm1/joint_states', '/arm1/tendon_command',
                          '/arm1/vsj_stiffness', '/arm1/collision', '/arm1/stiffness_ready'}
    assert not any(t.startswith('/tip_pose') for t in types)
    assert counts['/arm1/tendon_command'] == res['steps']
    assert [m.data for _, m in msgs['/arm1/stiffness_ready']][-1] is True
    p = msgs['/arm1/tip_pose'][-1][1].pose.position
    d = np.linalg.norm(np.array([p.x, p.y, p.z]) * 1e3 - np.array(res['goal_mm']))
    assert abs(d - res['final_distance_mm']) < 1e-2
    assert abs(res['final_distance_live_mm'] - res['final_distance_mm']) < 1e-2
    if shipped is not None:
        assert r.returncode == 0, res


def test_bringup_refuses_a_missing_checkpoint(tmp_path):
    res = bringup.run(checkpoint=str(tmp_path / 'none'), out=str(tmp_path))
    assert res['exit_code'] == 2 and 'does not exist' in res['error']
