"""The shipped checkpoints are complete, and the one_obstacle co-optimised one reaches the goal."""
import json
from pathlib import Path

import numpy as np
import pytest

from origami_ros.cli.paper import main as paper_main
from origami_ros.coopt.checkpoint import REQUIRED, is_complete, load_policy
from origami_ros.evaluation.rollout import run_episode

ROOT = Path(__file__).resolve().parents[2] / 'checkpoints'
SHIPPED = [p for p in sorted(ROOT.glob('*/*')) if p.is_dir()]
PAPER = [p for p in SHIPPED if p.name != 'any_goal']   # the paper's fixed-goal checkpoints


def test_shipped_checkpoints_exist():
    names = {(p.parent.name, p.name) for p in SHIPPED}
    assert ('one_obstacle', 'coopt') in names


@pytest.mark.parametrize('path', SHIPPED, ids=[f'{p.parent.name}/{p.name}' for p in SHIPPED])
def test_checkpoint_complete(path):
    assert is_complete(path), [f for f in REQUIRED if not (path / f).is_file()]
    d = json.loads((path / 'design.json').read_text())
    assert d['task'] == path.parent.name and d['n_modules'] == 5
    assert (path / 'command.txt').read_text().startswith('origami-train')


def test_one_obstacle_coopt_reaches_goal():
    pol = load_policy(ROOT / 'one_obstacle' / 'coopt', n_modules=5)
    ep = run_episode(pol)
    s = ep.summary()
    assert s['success'], s
    assert s['final_distance_mm'] < 3.0 and not s['collided']
    assert np.all(ep.converged)


def test_paper_coopt_and_reachability(tmp_path):
    assert paper_main(['coopt', '--checkpoints', str(ROOT), '--out', str(tmp_path)]) == 0
    rows = json.loads((tmp_path / 'results.json').read_text())
    assert len(rows) == len(PAPER)
    by = {(r['task'], r['design']): r for r in rows}
    assert by[('one_obstacle', 'coopt')]['success']
    assert (tmp_path / 'results.md').read_text().count('\n') == len(PAPER) + 2
    assert (tmp_path / 'curves.png').stat().st_size > 10_000
    assert paper_main(['reachability', '--checkpoints', str(ROOT), '--samples', '200',
                       '--out', str(tmp_path)]) == 0
    reach = {(r['task'], r['design']): r
             for r in json.loads((tmp_path / 'reachability.json').read_text())}
    # the baseline design cannot get near the goal at all; the co-optimised design can
    assert reach[('one_obstacle', 'S4')]['min_distance_mm'] > 50.0
    assert reach[('one_obstacle', 'coopt')]['min_distance_mm'] < 20.0
