"""Diagnose what PPO does to a demo-started policy in its first rollouts (coopt_mb).

    python tools/diag_demo_start.py --stop 400000 --csv diag.csv -- \
        --task two_obstacles --design coopt_mb --timesteps 2000000 --seed 1 --out /tmp/d1

Runs ``origami-train`` with the given arguments (same schedules as the full budget) and stops
after ``--stop`` steps. Before training and after every rollout it evaluates the deterministic
policy (one exact episode each) in three ways, to separate the causes of the early loss of the
cloned behaviour:

- ``d_now``: current policy, current design mode, current observation statistics (what
  ``evals.csv`` measures);
- ``d_design0``: current policy on the design mode at the start of PPO (design drift removed);
- ``d_rms0``: current policy with the observation statistics frozen at the start of PPO
  (VecNormalize drift removed);

plus PPO's value loss, explained variance, approximate KL, clip fraction, the policy std and
the design drift ``|mode - mode_0|`` (mean, stiffness units).
"""
from __future__ import annotations

import argparse
import copy
import csv
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
from stable_baselines3.common.running_mean_std import RunningMeanStd

import origami_ros.cli.train as train
import origami_ros.cli.train_run as train_run  # where the run uses them (patched below)
from origami_ros.coopt.callbacks import base_env
from origami_ros.evaluation.rollout import evaluate_batch

DISTS: list = []


class _Dist(train_run.DesignDistribution):
    def __init__(self, *a: Any, **kw: Any) -> None:
        super().__init__(*a, **kw)
        DISTS.append(self)


def main() -> int:
    """Parse ``--stop``/``--csv``, patch the trainer's evaluation callback, run it."""
    argv = sys.argv[1:]
    split = argv.index('--')
    p = argparse.ArgumentParser()
    p.add_argument('--stop', type=int, required=True)
    p.add_argument('--csv', required=True)
    args = p.parse_args(argv[:split])
    rows: list[dict] = []

    class Diag(train_run.EvalHistory):
        def _on_training_start(self) -> None:
            super()._on_training_start()
            self.vec = self.training_env
            self.rms0 = copy.deepcopy(self.vec.obs_rms)
            self.spec = base_env(self.vec).spec_task
            self.dist = DISTS[0] if DISTS else None
            self.mode0 = self.dist.mode() if self.dist is not None else None
            self._diag()

        def _act(self, rms: RunningMeanStd) -> Callable[[np.ndarray], np.ndarray]:
            v = self.vec

            def f(o: np.ndarray) -> np.ndarray:
                x = np.clip((o - rms.mean) / np.sqrt(rms.var + v.epsilon), -v.clip_obs, v.clip_obs)
                return self.model.predict(x.astype(np.float32), deterministic=True)[0]
            return f

        def _diag(self) -> None:
            mode = self.dist.mode()
            lv = self.model.logger.name_to_value
            row = {'timesteps': int(self.model.num_timesteps)}
            for k, rms, S in (('d_now', self.vec.obs_rms, mode), ('d_design0', self.vec.obs_rms,
                              self.mode0), ('d_rms0', self.rms0, mode)):
                r = evaluate_batch(self._act(rms), self.spec, S, 1)
                row[k] = round(float(r['final_distance_mm'][0]), 3)
            for k in ('value_loss', 'explained_variance', 'approx_kl', 'clip_fraction',
                      'policy_gradient_loss', 'entropy_loss'):
                v = lv.get(f'train/{k}')
                row[k] = None if v is None else round(float(v), 5)
            row['std'] = round(float(self.model.policy.log_std.exp().mean()), 4)
            row['design_drift'] = round(float(np.abs(mode - self.mode0).mean()), 4)
            row['ep_return'] = round(float(lv.get('episode/return', np.nan)), 3)
            rows.append(row)
            print(row, flush=True)
            with open(args.csv, 'w', newline='') as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(rows)

        def _on_rollout_end(self) -> None:
            super()._on_rollout_end()
            self._diag()

        def _on_step(self) -> bool:
            return self.model.num_timesteps < args.stop

    train_run.EvalHistory = Diag
    train_run.DesignDistribution = _Dist
    return train.main(argv[split + 1:] + ['--no-progress'])


if __name__ == '__main__':
    sys.exit(main())
