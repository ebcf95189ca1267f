"""Returns of the demo-started ``coopt_mb`` policy before any PPO update.

    python tools/diag_cloned_returns.py --seed 4 [--out returns.json]

Runs the ``coopt_mb`` start of ``origami-train`` (model warm start of the design distribution,
demonstrations, behaviour cloning, the training randomisation and safety margin of
config/training.yaml) for ``--seed`` on two_obstacles, then plays one episode on each of 64 arms
for several conditions and prints, per condition, the mean raw episode return (what PPO and the
design update see), the collision fraction and the final distances. Conditions: exploration std
added to the deterministic mean (0 = deterministic); design drawn from the distribution
(``dist``) or from its mean with a given spread (normalised units); randomised or exact arms.
A policy that stays far from the goal scores about 0 (no collisions, no margin cost).
"""
from __future__ import annotations

import argparse
import json

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from origami_ros.cli.train_config import ppo_kwargs
from origami_ros.coopt import DesignDistribution
from origami_ros.coopt.warm_start import behaviour_clone, demonstrations, model_warm_start
from origami_ros.envs.core import ReachCore
from origami_ros.envs.randomisation import Randomisation
from origami_ros.envs.vec_env import OrigamiReachVecEnv
from origami_ros.locate import load_config

TASK = 'two_obstacles'
N_MODULES = 5
# (exploration std, design spread or None for the distribution's own, randomised arms)
CONDITIONS = [(0.0, 0.0, False), (0.0, 0.0, True), (0.0, None, True), (0.6, None, True),
              (0.3, None, True), (0.6, 0.02, True), (0.0, 0.02, True)]


def main() -> int:
    """Parse the arguments, build the demo start, print and optionally write the returns."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seed', type=int, default=4)
    ap.add_argument('--episodes', type=int, default=64)
    ap.add_argument('--out', default=None, help='JSON file for the rows')
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = load_config('training')
    rnd = Randomisation.from_config(cfg['randomisation'])
    margin, cost = float(cfg['safety']['margin_mm']), float(cfg['safety']['cost'])
    ppo = {**cfg['ppo'], **cfg['task_overrides'].get(TASK, {})}
    venv = OrigamiReachVecEnv(cfg['n_envs'], TASK, N_MODULES, randomisation=rnd, seed=args.seed,
                              safety_margin_mm=margin, safety_cost=cost)
    vec = VecNormalize(venv, gamma=ppo['gamma'], **cfg['normalize'])
    model = PPO('MlpPolicy', vec, seed=args.seed, device='cpu',
                **ppo_kwargs(ppo, cfg['policy']))
    p = venv.core.model.params
    mb = cfg['coopt_mb']
    dist = DesignDistribution(3 * N_MODULES, p.s_min, p.s_max, mean0=cfg['coopt']['mean0'],
                              std0=cfg['coopt']['std0'], lr=mb['lr'], seed=args.seed)
    ws = model_warm_start(dist, venv.spec_task, venv.core.model, seed=args.seed,
                          margin_mm=margin, **mb['warm_start'])
    n = len(ws['demo_pairs']['stiffness'])
    core = ReachCore(venv.spec_task, n, model=venv.core.model, randomisation=rnd,
                     seed=args.seed + 1)
    obs, acts = demonstrations(core, ws['demo_pairs'], venv.spec_task.action_max_mm)
    behaviour_clone(model, vec, obs, acts, epochs=int(mb['demo_start']['epochs']),
                    lr=float(mb['demo_start']['lr']), seed=args.seed)
    rng = np.random.default_rng(0)
    B = args.episodes
    rows = []
    for std, spread, randomised in CONDITIONS:
        c = ReachCore(venv.spec_task, B, model=venv.core.model,
                      randomisation=rnd if randomised else None, seed=7,
                      safety_margin_mm=margin, safety_cost=cost)
        sd = dist.std if spread is None else spread
        z = np.clip(dist.mean_np + sd * rng.standard_normal((B, dist.dim)), -1.0, 1.0)
        c.set_stiffness(dist.to_stiffness(z))
        c.reset()
        ret = np.zeros(B)
        alive = np.ones(B, dtype=bool)
        collided = np.zeros(B, dtype=bool)
        final = np.zeros(B)
        for _ in range(venv.spec_task.max_steps):
            x = torch.as_tensor(vec.normalize_obs(c.observation()), dtype=torch.float32)
            with torch.no_grad():
                mu = model.policy.get_distribution(x).distribution.mean.numpy()
            a = np.clip(mu + std * rng.standard_normal(mu.shape), -1.0, 1.0)
            r, term, _, info = c.step(a)
            ret += r * alive
            collided |= info['collision'] & alive
            final = np.where(alive, info['distance'], final)
            alive &= ~term
        row = {'seed': args.seed, 'exploration_std': std,
               'design_spread': 'distribution' if spread is None else spread,
               'randomised': randomised, 'mean_return': round(float(ret.mean()), 2),
               'collided': round(float(collided.mean()), 3),
               'within_3mm': round(float(np.mean(final < 3.0)), 3),
               'median_final_mm': round(float(np.median(final)), 2)}
        rows.append(row)
        print(row, flush=True)
    if args.out:
        with open(args.out, 'w') as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
