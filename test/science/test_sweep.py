"""origami-sweep on local Ray: two tiny trials, a failing one, resume, aggregation."""
from __future__ import annotations

import json

import pytest
import yaml

from origami_ros.cli.sweep import expand, load_sweep, main, train_command
from origami_ros.coopt.checkpoint import is_complete

STEPS = 2048


def _config(tmp_path, methods):
    cfg = {'out': str(tmp_path / 'runs'), 'results': str(tmp_path / 'docs'), 'workers': 2,
           'tasks': {'one_obstacle': {'timesteps': STEPS}}, 'methods': methods,
           'train_args': ['--n-envs', '8', '--n-steps', '128', '--checkpoint-every', '1024',
                          '--set', 'evaluation.every=1024',
                          '--set', 'evaluation.randomised_episodes=2',
                          '--set', 'evaluation.snapshot_every=0']}
    path = tmp_path / 'sweep.yaml'
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_grid_expansion(tmp_path):
    cfg = load_sweep(_config(tmp_path, {'coopt': {'seeds': [0, 1]}, 'S4': {'seeds': [2]}}))
    cfg['grid'] = {'coopt.lr': [0.001, 0.01]}
    keys = [t.key for t in expand(cfg)]
    assert len(keys) == 2 * 2 + 2 and len(set(keys)) == len(keys)
    assert 'one_obstacle/coopt__coopt.lr=0.01/seed1' in keys


def test_method_restricted_to_some_tasks(tmp_path):
    path = _config(tmp_path, {'coopt': {'seeds': [0]}, 'S4': {'seeds': [1], 'tasks': ['reach']}})
    cfg = yaml.safe_load(path.read_text())
    cfg['tasks']['reach'] = {'timesteps': 100}
    path.write_text(yaml.safe_dump(cfg))
    keys = sorted(t.key for t in expand(load_sweep(path)))
    assert keys == ['one_obstacle/coopt/seed0', 'reach/S4/seed1', 'reach/coopt/seed0']
    cfg['methods']['S4']['tasks'] = ['two_obstacles']          # not a task of this sweep
    path.write_text(yaml.safe_dump(cfg))
    with pytest.raises(SystemExit, match='methods.S4.tasks'):
        load_sweep(path)


def test_named_variant_trains_its_design_with_its_settings(tmp_path):
    cfg = load_sweep(_config(tmp_path, {
        'coopt': {'seeds': [0]},
        'coopt_lr': {'design': 'coopt', 'set': {'coopt.lr': 0.01}, 'seeds': [0]}}))
    by_key = {t.key: t for t in expand(cfg)}
    assert set(by_key) == {'one_obstacle/coopt/seed0', 'one_obstacle/coopt_lr/seed0'}
    plain = train_command(by_key['one_obstacle/coopt/seed0'], tmp_path / 'a', [])
    variant = train_command(by_key['one_obstacle/coopt_lr/seed0'], tmp_path / 'b', [])
    assert plain[plain.index('--design') + 1] == 'coopt' and 'coopt.lr=0.01' not in plain
    assert variant[variant.index('--design') + 1] == 'coopt'
    assert variant[variant.index('coopt.lr=0.01') - 1] == '--set'
    cfg['grid'] = {'coopt.lr': [0.002]}            # a grid value wins over the method's own
    cmd = train_command(next(t for t in expand(cfg) if t.method == 'coopt_lr'), tmp_path, [])
    assert 'coopt.lr=0.002' in cmd and 'coopt.lr=0.01' not in cmd
    bad = yaml.safe_load((tmp_path / 'sweep.yaml').read_text())
    bad['methods']['coopt_lr']['set'] = ['coopt.lr=0.01']
    (tmp_path / 'sweep.yaml').write_text(yaml.safe_dump(bad))
    with pytest.raises(SystemExit, match='methods.coopt_lr.set'):
        load_sweep(tmp_path / 'sweep.yaml')


def test_small_sweep_runs_resumes_and_aggregates(tmp_path):
    # the third trial asks for a design that does not exist: it fails, the others must not
    path = _config(tmp_path, {'coopt': {'seeds': [0]}, 'S4': {'seeds': [0]}, 'S9': {'seeds': [0]}})
    assert main([str(path)]) == 1                       # a failed trial -> non-zero exit status
    runs = tmp_path / 'runs' / 'one_obstacle'
    for method in ('coopt', 'S4'):
        ck = runs / method / 'seed0'
        assert is_complete(ck), method
        assert json.loads((ck / 'manifest.json').read_text())['timesteps'] == STEPS
    state = json.loads((tmp_path / 'runs' / 'sweep_state.json').read_text())
    assert state['one_obstacle/S9/seed0']['status'] == 'failed'
    assert 'unknown design' in (runs / 'S9' / 'seed0.log').read_text()
    coopt = state['one_obstacle/coopt/seed0']
    assert coopt['status'] == 'done' and coopt['wall_s'] > 0
    rows = {r['method']: r for r in json.loads((tmp_path / 'docs' / 'results.json').read_text())}
    assert set(rows) == {'coopt', 'S4'}
    for r in rows.values():
        assert r['n_seeds'] == 1 and 0 <= r['successes'] <= 1
        # the table's distance is the checkpoint's own last deterministic evaluation
        ev = (runs / r['method'] / 'seed0' / 'evals.csv').read_text().splitlines()
        assert float(ev[-1].split(',')[2]) == r['final_distance_median_mm']
    assert (tmp_path / 'docs' / 'img' / 'sweep_one_obstacle.png').stat().st_size > 1000
    md = (tmp_path / 'docs' / 'results.md').read_text()
    assert '| one_obstacle | coopt |' in md and '| one_obstacle | S4 |' in md
    # second run: the finished trials are skipped (not retrained), the state keeps their times
    before = (runs / 'coopt' / 'seed0' / 'policy.zip').stat().st_mtime_ns
    cfg = yaml.safe_load(path.read_text())
    del cfg['methods']['S9']
    path.write_text(yaml.safe_dump(cfg))
    assert main([str(path)]) == 0
    assert (runs / 'coopt' / 'seed0' / 'policy.zip').stat().st_mtime_ns == before
