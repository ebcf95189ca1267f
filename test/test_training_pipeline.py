"""The whole learning pipeline on a tiny budget: train, checkpoint, resume, load, evaluate."""
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from origami_ros.coopt.checkpoint import REQUIRED, is_complete, load_policy, recover, write_atomic


@pytest.fixture(scope='module')
def trained(tmp_path_factory):
    from origami_ros.cli.train import main
    out = tmp_path_factory.mktemp('ckpt') / 'reach_coopt'
    rc = main(['--task', 'one_obstacle', '--design', 'coopt', '--timesteps', '2048', '--seed', '3',
               '--out', str(out), '--n-envs', '8', '--n-steps', '128', '--checkpoint-every', '1024',
               '--no-progress'])
    assert rc == 0
    return out


def test_checkpoint_contents(trained):
    for f in REQUIRED + ('curve.csv', 'curve.png', 'coopt_state.pt'):
        assert (trained / f).is_file(), f
    d = json.loads((trained / 'design.json').read_text())
    assert set(('stiffness', 'mean', 'std', 'task', 'n_modules')) <= set(d)
    assert d['task'] == 'one_obstacle' and d['n_modules'] == 5 and len(d['stiffness']) == 15
    assert all(0.4 <= s <= 2.5 for s in d['stiffness'])
    assert d['timesteps'] == 2048
    # two rollouts -> two design updates moved the means away from the centre
    assert np.abs(np.asarray(d['stiffness']) - 1.45).max() > 0
    assert (trained / 'command.txt').read_text().startswith('origami-train --task one_obstacle')
    assert len((trained / 'curve.csv').read_text().splitlines()) >= 2


def test_resume_continues(trained, tmp_path):
    import shutil
    from origami_ros.cli.train import main
    run = tmp_path / 'resumed'
    shutil.copytree(trained, run)
    before = (run / 'curve.csv').read_text().splitlines()
    assert main(['--task', 'one_obstacle', '--design', 'coopt', '--timesteps', '3072', '--out', str(run),
                 '--n-envs', '8', '--n-steps', '128', '--resume', '--no-progress']) == 0
    m = json.loads((run / 'manifest.json').read_text())
    assert m['timesteps'] == 3072
    after = (run / 'curve.csv').read_text().splitlines()
    assert after[:len(before)] == before and len(after) > len(before)


def test_interrupted_checkpoint_keeps_the_complete_one(trained, tmp_path):
    import shutil
    ck = tmp_path / 'ck'
    shutil.copytree(trained, ck)
    policy_bytes = (ck / 'policy.zip').read_bytes()

    def broken_writer(d: Path):
        (d / 'policy.zip').write_bytes(b'half')
        raise KeyboardInterrupt('simulated interruption')

    with pytest.raises(KeyboardInterrupt):
        write_atomic(ck, broken_writer)
    assert is_complete(ck) and (ck / 'policy.zip').read_bytes() == policy_bytes
    recover(ck)                                      # what the next run does first
    assert not (tmp_path / 'ck.staging').exists()
    # interruption between the two renames: DIR missing, DIR.previous complete
    ck.rename(tmp_path / 'ck.previous')
    recover(ck)
    assert is_complete(ck)


def test_eval_cli(trained, tmp_path):
    png = tmp_path / 'traj.png'
    r = subprocess.run([sys.executable, '-m', 'origami_ros.cli.evaluate', str(trained), '--episodes', '2',
                        '--plot', str(png)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    for k in ('success', 'final_distance_mm', 'min_distance_mm', 'collisions', 'steps', 'stiffness'):
        assert k in s
    assert s['final_distance_spread_mm'] == 0.0          # deterministic
    assert s['min_distance_mm'] <= s['final_distance_mm']
    assert 1 <= s['steps'] <= 100
    assert png.stat().st_size > 10_000


def test_checkpoint_for_other_arm_refused(trained):
    with pytest.raises(ValueError, match='5-module arm, this arm has 4'):
        load_policy(trained, n_modules=4)
    pol = load_policy(trained, n_modules=5)
    a = pol.act(np.zeros(39, dtype=np.float32))
    assert a.shape == (3,) and np.all(np.abs(a) <= 1)
    with pytest.raises(ValueError, match='39'):
        pol.act(np.zeros(30))
