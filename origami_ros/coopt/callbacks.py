"""Stable-Baselines3 glue: co-optimisation, schedules, training curve, evaluations, checkpoints."""
from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from .distribution import DesignDistribution


def linear_schedule(start: float, end: float = 0.0) -> Callable[[float], float]:
    """SB3 schedule: ``progress_remaining`` 1 -> 0 maps to ``start`` -> ``end``."""
    def f(progress_remaining: float) -> float:
        return end + (start - end) * progress_remaining
    return f


def base_env(env: Any) -> Any:
    """The innermost VecEnv (below VecNormalize and friends)."""
    while hasattr(env, 'venv'):
        env = env.venv
    return env


class EpisodeLog(BaseCallback):
    """Collects finished episodes (raw return, length, success, final distance) per env."""

    def __init__(self) -> None:
        super().__init__()
        # (timesteps, mean return, success rate, mean final distance, episodes)
        self.rows: list[tuple] = []
        self._buf: list[tuple] = []
        self.per_env_returns: dict[int, list] = {}

    def _on_step(self) -> bool:
        for i, info in enumerate(self.locals['infos']):
            ep = info.get('episode')
            if ep is not None:
                self._buf.append((ep['r'], ep['l'], info['success'], info['distance']))
                self.per_env_returns.setdefault(i, []).append(ep['r'])
        return True

    def _on_rollout_start(self) -> None:
        self.per_env_returns = {}

    def _on_rollout_end(self) -> None:
        if self._buf:
            a = np.array(self._buf, dtype=np.float64)
            self.rows.append((self.num_timesteps, a[:, 0].mean(), a[:, 2].mean(), a[:, 3].mean(),
                              len(a)))
            self.logger.record('episode/return', a[:, 0].mean())
            self.logger.record('episode/success_rate', a[:, 2].mean())
            self.logger.record('episode/final_distance_mm', a[:, 3].mean())
            self._buf = []


class EntropySchedule(BaseCallback):
    """Linear decay of PPO's entropy coefficient over the run (SB3 takes only a constant)."""

    def __init__(self, start: float, end: float, total_timesteps: int):
        super().__init__()
        self.start, self.end, self.total = start, end, max(1, int(total_timesteps))

    def _on_rollout_start(self) -> None:
        frac = min(1.0, self.model.num_timesteps / self.total)
        self.model.ent_coef = self.start + (self.end - self.start) * frac
        self.logger.record('train/ent_coef_scheduled', self.model.ent_coef)

    def _on_step(self) -> bool:
        return True


class CoOptCallback(BaseCallback):
    """Draws a design per env at each rollout start and updates the distribution after it.

    Every env keeps its design for the whole rollout (its episodes restart on the new design:
    the envs are reset at rollout start). ``R`` of a design is the mean raw return of the
    episodes that env finished in the rollout (its running episode's return if none finished).
    """

    def __init__(self, dist: DesignDistribution, episode_log: EpisodeLog):
        super().__init__()
        self.dist = dist
        self.log = episode_log
        self.z: np.ndarray | None = None
        self.updates = 0

    def _on_rollout_start(self) -> None:
        base = base_env(self.training_env)
        self.z, S = self.dist.sample(base.num_envs)
        base.set_designs(S)
        self.model._last_obs = self.training_env.reset()
        self.model._last_episode_starts = np.ones(base.num_envs, dtype=bool)

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        base = base_env(self.training_env)
        R = np.empty(base.num_envs)
        running = base.episode_returns
        for i in range(base.num_envs):
            rets = self.log.per_env_returns.get(i)
            R[i] = np.mean(rets) if rets else running[i]
        st = self.dist.update(self.z, R)
        self.updates += 1
        self.logger.record('design/loss', st['loss'])
        self.logger.record('design/mean_stiffness', float(self.dist.mode().mean()))
        self.logger.record('design/std_mean', float(self.dist.std.mean()))


class PeriodicCheckpoint(BaseCallback):
    """Calls ``save_fn()`` every ``every`` environment steps (at rollout ends)."""

    def __init__(self, every: int, save_fn: Callable[[], None]):
        super().__init__()
        self.every = int(every)
        self.save_fn = save_fn
        self._next = None

    def _on_training_start(self) -> None:
        self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_rollout_end(self) -> None:
        if self.model.num_timesteps >= self._next:
            self.save_fn()
            self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        return True


class LogStdBound(BaseCallback):
    """Keeps the Gaussian policy's log standard deviation in ``[low, high]`` (bounded exploration).

    SB3's state-independent ``log_std`` grows without bound under the entropy bonus (std
    2-3.4 in every run while actions are clipped to [-1, 1], so most training actions were
    saturated). Clamping it after every update keeps exploration inside the action range; the
    deterministic policy (the mean) is unaffected.
    """

    def __init__(self, low: float, high: float):
        super().__init__()
        if not low < high:
            raise ValueError(f'log_std bounds must satisfy low < high, got {low}, {high}')
        self.low, self.high = float(low), float(high)

    def clamp(self) -> None:
        """Clamp the policy's ``log_std`` in place."""
        with torch.no_grad():
            self.model.policy.log_std.clamp_(self.low, self.high)

    def _on_training_start(self) -> None:
        self.clamp()

    def _on_rollout_start(self) -> None:
        self.clamp()
        std = float(self.model.policy.log_std.detach().exp().mean())
        self.logger.record('train/policy_std_mean', std)

    def _on_training_end(self) -> None:
        self.clamp()

    def _on_step(self) -> bool:
        return True


class EvalHistory(BaseCallback):
    """Deterministic evaluation every ``every`` steps, appended to the run's history.

    ``eval_fn()`` returns a dict row (success, distance, ...); the rows survive resumes (they are
    written into every checkpoint as ``evals.csv``). ``snapshot_fn(steps)`` is called every
    ``snapshot_every`` steps (0 = never) to keep a copy of the policy in ``history/``.
    """

    def __init__(self, every: int, eval_fn: Callable[[], dict], rows: list[dict],
                 snapshot_every: int = 0, snapshot_fn: Callable[[int], None] | None = None):
        super().__init__()
        self.every = int(every)
        self.eval_fn = eval_fn
        self.rows = rows
        self.snapshot_every = int(snapshot_every)
        self.snapshot_fn = snapshot_fn
        self._next = None
        self._next_snap = None

    def _on_training_start(self) -> None:
        t = self.model.num_timesteps
        self._next = (t // self.every + 1) * self.every
        if self.snapshot_every:
            self._next_snap = (t // self.snapshot_every + 1) * self.snapshot_every

    def _on_rollout_end(self) -> None:
        t = self.model.num_timesteps
        if t >= self._next:
            row = {'timesteps': int(t), **self.eval_fn()}
            self.rows.append(row)
            for k, v in row.items():
                if k != 'timesteps' and isinstance(v, (int, float, bool)):
                    self.logger.record(f'eval/{k}', float(v))
            self._next = (t // self.every + 1) * self.every
        if self.snapshot_every and self.snapshot_fn is not None and t >= self._next_snap:
            self.snapshot_fn(int(t))
            self._next_snap = (t // self.snapshot_every + 1) * self.snapshot_every

    def _on_step(self) -> bool:
        return True


class DemoAnchor(BaseCallback):
    """Behaviour-cloning steps on the demonstrations after every PPO update, decaying to zero.

    A DAPG-style anchor (Rajeswaran et al. 2018), applied as separate steps: after each PPO
    update, ``epochs`` passes of mean-squared error between the policy's mean action and the
    demonstrated action on the demonstration states, with Adam at learning rate
    ``lr * max(0, 1 - t / decay_steps)`` (``t`` the step count, so the weight is zero from
    ``decay_steps`` on and a resumed run continues the schedule). Only the actor is trained (MLP
    and action head); states off the demonstrations are left to PPO.

    Args:
        vec: the VecNormalize wrapper (observations are normalised with its current statistics).
        obs: raw demonstration observations (M, obs).
        act: demonstrated actions (M, 3) in [-1, 1].
        lr: Adam learning rate at step 0.
        decay_steps: environment steps over which the learning rate falls linearly to 0.
        epochs: passes over the demonstrations per PPO update.
        batch: minibatch size.
        seed: shuffling seed.
    """

    def __init__(self, vec: Any, obs: np.ndarray, act: np.ndarray, lr: float, decay_steps: int,
                 epochs: int = 1, batch: int = 256, seed: int = 0):
        super().__init__()
        if len(obs) != len(act) or len(obs) == 0:
            raise ValueError(f'DemoAnchor needs as many (> 0) observations as actions, got '
                             f'{len(obs)} and {len(act)}')
        self.vec = vec
        self.obs = np.asarray(obs, dtype=np.float64)
        self.act = torch.as_tensor(act, dtype=torch.float32)
        self.lr, self.decay_steps = float(lr), max(1, int(decay_steps))
        self.epochs, self.batch = int(epochs), int(batch)
        self.gen = torch.Generator().manual_seed(int(seed))
        self.opt: torch.optim.Optimizer | None = None
        self.last_mse = float('nan')

    def weight(self, steps: int) -> float:
        """The schedule: 1 at step 0, linearly 0 at ``decay_steps`` and after."""
        return max(0.0, 1.0 - steps / self.decay_steps)

    def _on_training_start(self) -> None:
        pol = self.model.policy
        params = list(pol.mlp_extractor.policy_net.parameters()) + \
            list(pol.action_net.parameters())
        self.opt = torch.optim.Adam(params, lr=self.lr)

    def _on_rollout_start(self) -> None:
        t = int(self.model.num_timesteps)
        lr = self.lr * self.weight(t)
        self.logger.record('train/demo_anchor_lr', lr)
        if t == 0 or lr <= 0.0:     # no PPO update yet, or the anchor has decayed
            return
        for g in self.opt.param_groups:
            g['lr'] = lr
        x = torch.as_tensor(self.vec.normalize_obs(self.obs), dtype=torch.float32)
        pol = self.model.policy
        pol.set_training_mode(True)
        for _ in range(self.epochs):
            perm = torch.randperm(len(x), generator=self.gen)
            for i in range(0, len(x), self.batch):
                idx = perm[i:i + self.batch]
                mean = pol.get_distribution(x[idx]).distribution.mean
                loss = ((mean - self.act[idx]) ** 2).mean()
                self.opt.zero_grad()
                loss.backward()
                self.opt.step()
                self.last_mse = float(loss.detach())
        pol.set_training_mode(False)
        self.logger.record('train/demo_anchor_mse', self.last_mse)

    def _on_step(self) -> bool:
        return True
