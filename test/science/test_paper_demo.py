"""``origami-paper stiffness-demo`` (docs/spec/tasks.md, the two stiffness demonstrations)."""
import json
import os
from types import SimpleNamespace

import numpy as np
import pytest
from matplotlib.image import imread

from origami_ros.cli import paper

STRAIGHT_TIP_Z = 37.5 * 4 + 1.5


def _check_png(path, min_bytes=10_000):
    assert os.path.isfile(path)
    with open(path, 'rb') as f:
        data = f.read()
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    assert len(data) > min_bytes
    img = imread(path)
    assert img.shape[0] > 200 and img.shape[1] > 200
    assert img[..., :3].std() > 0.02   # not a blank canvas


def _no_temp_files(out):
    assert not [f for f in os.listdir(out) if f.endswith('.tmp')]


class FakeModel:
    """Stand-in with the ForwardModel API: a smooth made-up tip map (tests the plumbing only)."""

    def __init__(self):
        self.calls = 0

    def _tip(self, D, S):
        D = np.asarray(D, float)
        S = np.asarray(S, float)
        w = S.reshape(S.shape[:-1] + (4, 3)).mean(axis=-2)
        ang = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
        pull = D / w
        x = -(pull * np.cos(ang)).sum(-1) * 0.3
        y = -(pull * np.sin(ang)).sum(-1) * 0.3
        z = STRAIGHT_TIP_Z - 0.1 * np.linalg.norm(pull, axis=-1)
        return np.stack([x, y, z], axis=-1)

    def solve(self, D, S, start=None):
        self.calls += 1
        return SimpleNamespace(tip_position=self._tip(D, S), converged=True)

    def solve_batch(self, D, S, start=None):
        self.calls += 1
        conv = np.ones(len(D), dtype=bool)
        conv[::7] = False
        return SimpleNamespace(tip_position=self._tip(D, S), converged=conv)


def test_plumbing_with_a_stand_in_model(tmp_path):
    out = tmp_path / 'demo'
    m = paper.stiffness_demo(str(out), samples=50, seed=3, points=11, chunk=16, progress=False,
                             model=FakeModel())
    for name in ('trajectories.png', 'workspace.png'):
        _check_png(out / name)
    _no_temp_files(out)
    saved = json.loads((out / 'metrics.json').read_text())
    assert saved == json.loads(json.dumps(m))
    assert saved['samples'] == 50 and saved['seed'] == 3
    assert set(saved['final_tips_mm']) == {'S1', 'S2', 'S3'}
    assert set(saved['hull_volume_mm3']) == {'S4', 'S5'}
    # the stand-in flags every 7th solve of each chunk of 16 as not converged: 3+3+3+1 of 50
    assert saved['n_converged'] == {'S4': 40, 'S5': 40}
    data = np.load(out / 'demo_data.npz')
    np.testing.assert_allclose(data['D_path'][-1], [128.0, 100.0, 100.0])
    np.testing.assert_allclose(data['D_path'][0], 0.0)
    assert data['D_samples'].shape == (50, 3)
    assert data['D_samples'].min() >= 0 and data['D_samples'].max() <= 170
    # same seed, same samples
    m2 = paper.stiffness_demo(str(tmp_path / 'again'), samples=50, seed=3, points=11, chunk=16,
                              progress=False, model=FakeModel())
    assert m2['hull_volume_mm3'] == m['hull_volume_mm3']


def test_designs_and_actuation():
    np.testing.assert_array_equal(paper.S2, np.roll(paper.S1, 1))
    np.testing.assert_array_equal(paper.S3, np.roll(paper.S1, 2))
    assert paper.S2[0] == 1.06 and paper.S3[:2].tolist() == [1.23, 1.06]
    assert paper.S5.tolist() == [0.8, 2.5, 0.8] * 3 + [2.5, 0.8, 0.8]
    np.testing.assert_allclose(paper.actuation(0.5), [64.0, 100 * np.sin(np.pi / 4), 25.0])


def test_hull_volume():
    cube = np.array([[x, y, z] for x in (0, 2) for y in (0, 3) for z in (0, 5)], float)
    assert paper.hull_volume(cube) == pytest.approx(30.0)
    assert paper.hull_volume(cube[:3]) == 0.0
    assert paper.hull_volume(np.c_[cube[:, :2], np.zeros(8)]) == 0.0   # flat


def test_cli_parser_registry():
    assert 'stiffness-demo' in paper.SUBCOMMANDS
    with pytest.raises(SystemExit):
        paper.main([])
    with pytest.raises(SystemExit):
        paper.main(['stiffness-demo'])   # --out is required


def test_stiffness_demo_with_the_model(tmp_path, capsys):
    out = tmp_path / 'demo'
    rc = paper.main(['stiffness-demo', '--out', str(out), '--samples', '200', '--seed', '1',
                     '--points', '41', '--no-progress'])
    assert rc == 0
    assert 'hull_volume_mm3' in capsys.readouterr().out
    for name in ('trajectories.png', 'workspace.png'):
        _check_png(out / name)
    _no_temp_files(out)
    m = json.loads((out / 'metrics.json').read_text())
    assert m['samples'] == 200 and m['seed'] == 1
    # the start is the straight arm
    np.testing.assert_allclose(m['start_tip_mm'], [0, 0, STRAIGHT_TIP_Z], atol=1e-6)
    tips = {k: np.array(v) for k, v in m['final_tips_mm'].items()}
    for v in tips.values():
        assert np.all(np.isfinite(v)) and v[2] <= STRAIGHT_TIP_Z + 1e-6
        assert np.linalg.norm(v - [0, 0, STRAIGHT_TIP_Z]) > 5.0   # the arm did move
    for a, b in (('S1', 'S2'), ('S1', 'S3'), ('S2', 'S3')):
        assert np.linalg.norm(tips[a] - tips[b]) > 5.0
    assert all(m['trajectory_converged'].values())
    for k in ('S4', 'S5'):
        assert m['hull_volume_mm3'][k] > 0
        assert m['n_converged'][k] >= 0.9 * 200
    data = np.load(out / 'demo_data.npz')
    for k in ('S4', 'S5'):
        pts = data[f'tips_{k}'][data[f'converged_{k}']]
        assert np.all(np.isfinite(pts))
        assert np.all(pts[:, 2] <= STRAIGHT_TIP_Z + 1e-6)
    for k in ('S1', 'S2', 'S3'):
        tr = data[f'trajectory_{k}']
        assert np.all(tr[:, 2] <= STRAIGHT_TIP_Z + 1e-6)
        # quasi-static path: no jumps between neighbouring samples of t
        assert np.linalg.norm(np.diff(tr, axis=0), axis=-1).max() < 20.0
