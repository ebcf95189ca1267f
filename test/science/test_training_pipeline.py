"""The whole learning pipeline on a tiny budget: train, checkpoint, resume, load, evaluate."""
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from stable_baselines3 import PPO
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from origami_ros.cli.train import main
from origami_ros.coopt.checkpoint import REQUIRED, is_complete, load_policy, recover, write_atomic
from origami_ros.evaluation.rollout import run_episode


@pytest.fixture(scope='module')
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp('ckpt') / 'reach_coopt'
    rc = main(['--task', 'one_obstacle', '--design', 'coopt', '--timesteps', '2048',
               '--seed', '3', '--out', str(out), '--n-envs', '8', '--n-steps', '128',
               '--checkpoint-every', '1024',
               '--set', 'evaluation.every=1024', '--set', 'evaluation.snapshot_every=1024',
               '--no-progress'])
    assert rc == 0
    return out


def test_checkpoint_contents(trained):
    for f in REQUIRED + ('curve.csv', 'curve.png', 'coopt_state.pt'):
        assert (trained / f).is_file(), f
    d = json.loads((trained / 'design.json').read_text())
    assert {'stiffness', 'mean', 'std', 'task', 'n_modules'} <= set(d)
    assert d['task'] == 'one_obstacle' and d['n_modules'] == 5 and len(d['stiffness']) == 15
    assert all(0.4 <= s <= 2.5 for s in d['stiffness'])
    assert d['timesteps'] == 2048
    # two rollouts -> two design updates moved the means away from the centre
    assert np.abs(np.asarray(d['stiffness']) - 1.45).max() > 0
    assert (trained / 'command.txt').read_text().startswith('origami-train --task one_obstacle')
    assert len((trained / 'curve.csv').read_text().splitlines()) >= 2


def _lr_by_step(run: Path) -> dict[int, float]:
    """train/learning_rate per step from the run's TensorBoard logs (not the trainer's)."""
    out = {}
    for d in sorted((run / 'tensorboard').iterdir()):
        acc = EventAccumulator(str(d))
        acc.Reload()
        if 'train/learning_rate' in acc.Tags()['scalars']:
            out.update({e.step: e.value for e in acc.Scalars('train/learning_rate')})
    return out


def test_resume_continues_the_schedules(trained, tmp_path):
    """An interrupted run (checkpoint at 2048 of a 5120-step budget) resumes on its schedule."""
    run = tmp_path / 'interrupted'
    shutil.copytree(trained, run)
    cfg = yaml.safe_load((run / 'config.yaml').read_text())
    cfg['timesteps'] = 5120                     # what an interrupted 5120-step run leaves behind
    (run / 'config.yaml').write_text(yaml.safe_dump(cfg))
    before = (run / 'curve.csv').read_text().splitlines()
    evals_before = (run / 'evals.csv').read_text().splitlines()
    args = ['--task', 'one_obstacle', '--design', 'coopt', '--out', str(run), '--n-envs', '8',
            '--n-steps', '128', '--no-progress', '--resume']
    with pytest.raises(SystemExit, match='--extend'):
        main(args + ['--timesteps', '3072'])    # a different budget is not a resume
    assert main(args + ['--timesteps', '5120']) == 0
    assert json.loads((run / 'manifest.json').read_text())['timesteps'] == 5120
    after = (run / 'curve.csv').read_text().splitlines()
    assert after[:len(before)] == before and len(after) > len(before)
    evals = (run / 'evals.csv').read_text().splitlines()
    assert evals[:len(evals_before)] == evals_before and len(evals) > len(evals_before)
    # learning rate 2.5e-4 -> 0 linearly over the 5120-step budget, continuing past the resume
    # (SB3 logs the rate of the update after rollout t at the next dump, step t + 1024)
    lr = _lr_by_step(run)
    for step in (4096, 5120):
        assert lr[step] == pytest.approx(2.5e-4 * (1 - (step - 1024) / 5120), rel=1e-4)


def test_extend_is_explicit_and_recorded(trained, tmp_path):
    run = tmp_path / 'extended'
    shutil.copytree(trained, run)
    args = ['--task', 'one_obstacle', '--design', 'coopt', '--out', str(run), '--n-envs', '8',
            '--n-steps', '128', '--no-progress']
    with pytest.raises(SystemExit, match='must exceed'):
        main(args + ['--timesteps', '2048', '--extend'])
    assert main(args + ['--timesteps', '3072', '--extend']) == 0
    cfg = yaml.safe_load((run / 'config.yaml').read_text())
    assert cfg['timesteps'] == 3072 and cfg['history'][-1]['extended_from'] == 2048
    assert len((run / 'command.txt').read_text().splitlines()) == 2


def test_policy_std_is_bounded_and_history_kept(trained):
    cfg = yaml.safe_load((trained / 'config.yaml').read_text())
    lo, hi = cfg['training']['policy']['log_std_bounds']
    log_std = PPO.load(str(trained / 'policy.zip'), device='cpu').policy.log_std.detach().numpy()
    assert np.all(log_std <= hi + 1e-6) and np.all(log_std >= lo - 1e-6)
    # an evaluation every 1024 steps, each the deterministic policy on the design of that moment
    rows = (trained / 'evals.csv').read_text().splitlines()
    assert rows[0].startswith('timesteps,success,final_distance_mm,collided')
    assert [int(r.split(',')[0]) for r in rows[1:]] == [1024, 2048]
    snaps = sorted(p.name for p in (trained / 'history').iterdir())
    assert snaps == ['step_000001024', 'step_000002048']
    # the last snapshot is the final policy: the same deterministic episode
    final = run_episode(load_policy(trained)).summary()['final_distance_mm']
    last = float(rows[-1].split(',')[2])
    assert final == pytest.approx(last, abs=1e-6)


def test_interrupted_checkpoint_keeps_the_complete_one(trained, tmp_path):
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
    r = subprocess.run([sys.executable, '-m', 'origami_ros.cli.evaluate', str(trained),
                        '--episodes', '2', '--plot', str(png)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    for k in ('success', 'final_distance_mm', 'min_distance_mm', 'collisions', 'steps',
              'stiffness'):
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


def test_ship_checkpoint_drops_logs_and_snapshots(trained, tmp_path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / 'tools'))
    from ship_checkpoint import ship  # noqa: PLC0415 - tools/ is not a package
    dst = tmp_path / 'shipped'
    ship(trained, dst)
    assert is_complete(dst)
    assert not (dst / 'tensorboard').exists() and not (dst / 'history').exists()
    for f in ('policy.zip', 'evals.csv', 'command.txt', 'design.json'):
        assert (dst / f).read_bytes() == (trained / f).read_bytes()
    assert (trained / 'history').is_dir()                 # the source is left as it was
    with pytest.raises(SystemExit, match='not a complete checkpoint'):
        ship(tmp_path / 'nothing', tmp_path / 'x')
