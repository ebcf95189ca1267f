"""``TrainingRun.act`` (the evaluations' policy call) gives SB3's ``predict`` actions (issue 25).

``act`` skips ``predict``'s per-call set-up (every module switched to eval mode again, the input
checks) and passes the normalised observations through the same ``_predict`` and clip. The
reference is SB3's ``predict`` itself: equal actions, bit for bit, for batches of several
sizes, with observations far outside the normalisation's range (clipped by it) and actions
beyond [-1, 1] (clipped), after the policy was left in training mode, and for one observation.
"""
import numpy as np
import pytest
import torch

from origami_ros.cli.train import _parse
from origami_ros.cli.train_run import TrainingRun


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp('act') / 'ck'
    r = TrainingRun(_parse(['--task', 'one_obstacle', '--design', 'coopt', '--timesteps', '8192',
                            '--out', str(out), '--n-envs', '4', '--n-steps', '16']), [])
    rng = np.random.default_rng(3)
    # normalisation statistics and weights away from their initial values
    r.vec.obs_rms.mean = rng.normal(size=r.vec.obs_rms.mean.shape) * 5
    r.vec.obs_rms.var = rng.uniform(0.5, 40.0, size=r.vec.obs_rms.var.shape)
    with torch.no_grad():
        for p in r.model.policy.parameters():
            p.add_(torch.as_tensor(rng.normal(size=tuple(p.shape)) * 0.5, dtype=p.dtype))
    return r


def _predict(run, o):
    return run.model.predict(run.vec.normalize_obs(o), deterministic=True)[0]


@pytest.mark.parametrize('B', [1, 16, 64])
def test_act_is_predict_bit_for_bit(run, B):
    rng = np.random.default_rng(B)
    size = run.vec.observation_space.shape[0]
    for scale in (1.0, 30.0, 300.0):
        o = rng.normal(size=(B, size)) * scale
        run.model.policy.set_training_mode(True)    # as PPO's update leaves it
        a = run.act(o)
        assert not run.model.policy.training
        ref = _predict(run, o)
        assert a.dtype == ref.dtype and a.shape == ref.shape == (B, 3)
        np.testing.assert_array_equal(a, ref)
    assert np.abs(a).max() == 1.0       # some actions were clipped at this scale


def test_one_observation_goes_to_predict(run):
    o = np.random.default_rng(0).normal(size=run.vec.observation_space.shape[0]) * 10
    np.testing.assert_array_equal(run.act(o), _predict(run, o))
    assert run.act(o).shape == (3,)
