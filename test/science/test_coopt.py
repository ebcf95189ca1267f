"""Design distribution: score-function update on a toy return with a known best design.

Also the model-based warm start of ``coopt_mb``: its best pair is checked from outside, and the
scripted demonstrations and behaviour cloning do what they say, and the frozen observation
statistics of ``coopt_mb_steady`` stay frozen through training steps and a save / load, and its
demonstration anchor moves only the actor, towards the demonstrations, with a weight that decays
to zero on schedule.
"""
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecNormalize

from origami_ros.coopt import DesignDistribution
from origami_ros.coopt.callbacks import DemoAnchor
from origami_ros.coopt.warm_start import (
    FrozenRunningMeanStd,
    behaviour_clone,
    demonstrations,
    freeze_obs_stats,
    model_warm_start,
)
from origami_ros.envs import load_task
from origami_ros.envs.collision import min_clearance
from origami_ros.envs.core import ReachCore
from origami_ros.envs.vec_env import OrigamiReachVecEnv
from origami_ros.model import ForwardModel


def test_moves_to_known_optimum_and_shrinks():
    best = np.array([0.5, -0.5, 0.2, -0.8])          # normalised coordinates
    dist = DesignDistribution(4, lr=0.03, seed=0)
    std0 = dist.std.copy()
    for _ in range(400):
        z, S = dist.sample(64)
        zc = dist.to_normalised(S)                   # what the simulator saw (clipped)
        R = -np.sum((zc - best) ** 2, axis=1)
        dist.update(z, R)
    assert np.abs(dist.mean_np - best).max() < 0.1
    assert np.all(dist.std < 0.5 * std0)
    np.testing.assert_allclose(dist.mode(), dist.to_stiffness(best), atol=0.12)


def test_samples_clipped_logprob_unclipped():
    dist = DesignDistribution(3, std0=2.0, seed=1)
    z, S = dist.sample(1000)
    assert np.abs(z).max() > 1.0                       # unclipped samples leave the range...
    assert S.min() >= 0.4 and S.max() <= 2.5           # ...the simulator never sees that
    lp = dist.log_prob(z).detach().numpy()
    ref = (-0.5 * z ** 2 / 4.0 - np.log(2.0) - 0.5 * np.log(2 * np.pi)).sum(1)
    np.testing.assert_allclose(lp, ref, rtol=1e-10)


def test_defaults_and_coordinates():
    dist = DesignDistribution(15)
    np.testing.assert_allclose(dist.mean_np, 0.0)
    np.testing.assert_allclose(dist.std, 0.577)
    np.testing.assert_allclose(dist.mode(), 1.45)
    np.testing.assert_allclose(dist.to_stiffness([-1, 1, 5]), [0.4, 2.5, 2.5])
    with pytest.raises(ValueError):
        dist.update(np.zeros((4, 15)), np.array([1.0, np.nan, 0, 0]))


def test_state_roundtrip():
    a = DesignDistribution(3, seed=2)
    z, _ = a.sample(8)
    a.update(z, np.arange(8.0))
    b = DesignDistribution(3, seed=99)
    b.load_state_dict(a.state_dict())
    np.testing.assert_allclose(a.mean_np, b.mean_np)
    np.testing.assert_allclose(a.sample(4)[0], b.sample(4)[0])


def test_model_warm_start_finds_a_reaching_clear_design():
    """Its best pair, checked from outside: solve the path, measure, check the clearance."""
    task = load_task('two_obstacles')
    fm = ForwardModel(5)
    d = DesignDistribution(15, 0.4, 2.5, seed=0)
    rep = model_warm_start(d, task, fm, seed=0, population=256, generations=10, margin_mm=3.0)
    S, D = np.array(rep['best_stiffness']), np.array(rep['best_displacement_mm'])
    eq = None
    for k in range(1, 5):
        eq = fm.solve(D * k / 4, S, start=eq)
        # 3 mm margin = 1 mm clearance + 2 mm
        assert min_clearance(eq.plate_poses, task.obstacles)[()] >= 2.0
    dist = np.linalg.norm(eq.tip_position - task.goal)
    assert abs(dist - rep["best_score_mm"]) < 1e-6            # clear path: no penalty in the score
    assert dist < 10.0                     # random designs come within 3 mm of ~6 % of such goals
    # the distribution now sits on the elites: narrow, and its mode is a good design
    assert d.std.mean() < 0.3 and np.all(d.std >= 0.1 - 1e-12)   # from 0.577
    assert rep['demo_pairs']['stiffness']


def test_demonstrations_and_behaviour_cloning():
    task = load_task('reach')
    pairs = {'stiffness': [[1.0] * 15, [2.0] * 15],
             'displacement_mm': [[30.0, 0.0, 12.0], [0.0, 22.0, 7.0]]}
    core = ReachCore(task, 2)
    obs, act = demonstrations(core, pairs, task.action_max_mm)
    assert obs.shape == (200, 39) and np.all(np.abs(act) <= 1.0)
    np.testing.assert_allclose(core.d_cmd, pairs['displacement_mm'])       # reached and held
    vec = VecNormalize(OrigamiReachVecEnv(2, 'reach'))
    model = PPO('MlpPolicy', vec, n_steps=64, batch_size=64, device='cpu', seed=0)
    x = vec.normalize_obs(obs)
    before = float(((model.predict(x, deterministic=True)[0] - act) ** 2).mean())
    mse = behaviour_clone(model, vec, obs, act, epochs=40)
    pred = model.predict(vec.normalize_obs(obs), deterministic=True)[0]
    after = float(((pred - act) ** 2).mean())
    assert after < 0.5 * before and abs(after - mse) < 0.05


def test_frozen_obs_stats_stay_put_and_survive_save_load(tmp_path):
    vec = VecNormalize(OrigamiReachVecEnv(4, 'reach', seed=0), gamma=0.99)
    vec.reset()
    rng = np.random.default_rng(0)
    for _ in range(5):                                   # running statistics move
        vec.step(rng.uniform(-1, 1, (4, 3)).astype(np.float32))
    mean, var = vec.obs_rms.mean.copy(), vec.obs_rms.var.copy()
    freeze_obs_stats(vec)
    ret_count = vec.ret_rms.count
    for _ in range(20):
        vec.step(rng.uniform(-1, 1, (4, 3)).astype(np.float32))
    vec.reset()
    np.testing.assert_array_equal(vec.obs_rms.mean, mean)
    np.testing.assert_array_equal(vec.obs_rms.var, var)
    assert vec.ret_rms.count > ret_count                 # reward normalisation still runs
    raw = rng.normal(size=(3, mean.size))
    expect = np.clip((raw - mean) / np.sqrt(var + vec.epsilon), -vec.clip_obs, vec.clip_obs)
    np.testing.assert_allclose(vec.normalize_obs(raw), expect, rtol=1e-6)
    vec.save(str(tmp_path / 'v.pkl'))
    back = VecNormalize.load(str(tmp_path / 'v.pkl'), OrigamiReachVecEnv(4, 'reach', seed=1))
    assert isinstance(back.obs_rms, FrozenRunningMeanStd)
    back.reset()
    back.step(rng.uniform(-1, 1, (4, 3)).astype(np.float32))
    np.testing.assert_array_equal(back.obs_rms.mean, mean)



def _params(module):
    return [p.detach().clone() for p in module.parameters()]


def test_demo_anchor_trains_only_the_actor_and_decays_to_zero():
    vec = VecNormalize(OrigamiReachVecEnv(2, 'reach', seed=0))
    model = PPO('MlpPolicy', vec, n_steps=64, batch_size=64, device='cpu', seed=0)
    model.set_logger(configure(None, []))
    rng = np.random.default_rng(0)
    obs = np.stack([vec.reset()[0] for _ in range(8)]) + rng.normal(0, 1, (8, 39))
    act = rng.uniform(-0.8, 0.8, (8, 3)).astype(np.float32)
    anchor = DemoAnchor(vec, obs, act, lr=1e-2, decay_steps=1000, epochs=5)
    assert [anchor.weight(t) for t in (0, 250, 500, 1000, 5000)] == [1.0, 0.75, 0.5, 0.0, 0.0]
    anchor.init_callback(model)
    anchor.on_training_start(locals(), globals())
    pol = model.policy

    def mse():
        x = vec.normalize_obs(obs)
        return float(((model.predict(x, deterministic=True)[0] - act) ** 2).mean())

    value, log_std, actor = (_params(pol.mlp_extractor.value_net) + _params(pol.value_net),
                             pol.log_std.detach().clone(), _params(pol.action_net))
    before = mse()
    model.num_timesteps = 0             # before the first PPO update: nothing happens
    anchor.on_rollout_start()
    assert mse() == before
    model.num_timesteps = 100
    for _ in range(10):
        anchor.on_rollout_start()
    assert mse() < 0.5 * before
    for a, b in zip(value, _params(pol.mlp_extractor.value_net) + _params(pol.value_net)):
        assert torch.equal(a, b)        # the critic is untouched
    assert torch.equal(log_std, pol.log_std.detach())
    assert any(not torch.equal(a, b) for a, b in zip(actor, _params(pol.action_net)))
    model.num_timesteps = 1000          # decayed: no more change
    frozen = _params(pol)
    anchor.on_rollout_start()
    assert all(torch.equal(a, b) for a, b in zip(frozen, _params(pol)))
    with pytest.raises(ValueError, match='as many'):
        DemoAnchor(vec, obs, act[:3], lr=1e-3, decay_steps=10)
