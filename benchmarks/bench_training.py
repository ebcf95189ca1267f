#!/usr/bin/env python3
"""Training throughput: environment steps per second inside PPO, co-optimisation on.

    python benchmarks/bench_training.py [--steps 65536] [--checkpoint-every N] [--out ...]

Runs ``origami-train``'s exact set-up (config/training.yaml: 64 batched envs, n_steps 128,
batch 512, 10 epochs, VecNormalize, the co-optimisation callback) on ``one_obstacle`` for
``--steps`` steps and reports steps/s (rollout and PPO updates included) and the projected wall
time of the paper's 4 M-step budget. In the same run (``--null`` on by default) SB3's PPO with the
same settings (config/training.yaml's ``ppo``, ``policy``, ``normalize``; 64 envs, one torch
thread) learns on a zero-cost env of the same spaces and episode length for the same steps:
``ratio_to_null_ppo`` = training steps/s / null steps/s (1.0: the env and co-optimisation cost
nothing). The training figure includes start-up and the final checkpoint, the null figure only
``learn()``, so the ratio is a lower bound (torch's lazily imported compiler stack, which the
first optimiser built in the process pays, is imported before either is timed).
``ratio_run`` counts the same scope on both sides: the null run is timed from building its
``VecNormalize`` and PPO to its saved ``policy.zip`` and ``vecnormalize.pkl`` (the training run:
``origami-train``'s ``main`` from argument parsing to its checkpoint; what it does more, the
env's set-up and numba's first kernel load, the final evaluation, the policy export, the curve
plot and the co-optimisation state, is the env's and co-optimisation's cost). ``phases``
splits both runs' time (wall and CPU) into PPO's rollouts (``collect_rollouts``: env steps,
policy forward passes, callbacks, the co-optimisation's design updates and the periodic
evaluations) and updates (``PPO.train``);
``ratio_loop`` = null (rollouts + updates) / training (rollouts + updates) is the steady-state
ratio, without start-up, the initial evaluation and the checkpoint (what a 4 M-step run sees).
``*_update_normalised`` (:func:`update_normalised`): the CPU ratios with each side counted in
units of its own PPO updates' CPU, the same work on both sides (the shared machine runs one
side up to 40 % slower than the other at times, every phase alike). ``--rounds R``: R rounds
of the two runs, each in a fresh process (``bench_training_rounds.py``, which says why).
Prints a table and writes JSON.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from origami_ros.cli.train import main as train

from _report import write_report

if TYPE_CHECKING:
    from collections.abc import Callable, Iterator

    from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices

NULL_EPISODE = 100      # steps per episode of the zero-cost env (config/tasks.yaml's max_steps)


def null_ppo_steps_per_s(steps: int, n_envs: int = 64) -> dict:
    """SB3 PPO with origami-train's settings on a zero-cost VecEnv: ``learn()`` steps/s."""
    import torch  # noqa: PLC0415 - heavy, only for this baseline
    from gymnasium import spaces  # noqa: PLC0415
    from stable_baselines3 import PPO  # noqa: PLC0415
    from stable_baselines3.common.vec_env import VecEnv, VecNormalize  # noqa: PLC0415

    from origami_ros.cli.train import ppo_kwargs  # noqa: PLC0415
    from origami_ros.envs.vec_env import OrigamiReachVecEnv  # noqa: PLC0415
    from origami_ros.locate import load_config  # noqa: PLC0415

    proto = OrigamiReachVecEnv(1, 'one_obstacle')

    class NullVecEnv(VecEnv):
        """Zero observations and rewards, fixed-length episodes: the env costs nothing."""

        def __init__(self) -> None:
            self.render_mode = None
            super().__init__(n_envs, proto.observation_space, proto.action_space)
            self.t = 0
            self.obs = np.zeros((n_envs,) + proto.observation_space.shape, dtype=np.float32)

        def reset(self):
            self.t = 0
            return self.obs.copy()

        def step_async(self, actions: np.ndarray):
            self.actions = actions

        def step_wait(self):
            self.t += 1
            done = np.full(n_envs, self.t % NULL_EPISODE == 0)
            infos = [{'terminal_observation': self.obs[0], 'TimeLimit.truncated': True,
                      'episode': {'r': 0.0, 'l': NULL_EPISODE}} if d else {} for d in done]
            return self.obs.copy(), np.zeros(n_envs, dtype=np.float32), done, infos

        def close(self):
            pass

        def get_attr(self, name: str, indices: VecEnvIndices = None):
            return [getattr(self, name)] * n_envs

        def set_attr(self, name: str, value: Any, indices: VecEnvIndices = None):
            setattr(self, name, value)

        def env_method(self, name: str, *a: Any, indices: VecEnvIndices = None, **kw: Any):
            return [None] * n_envs

        def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None):
            return [False] * n_envs

    assert isinstance(proto.observation_space, spaces.Box)
    cfg = load_config('training')
    torch.set_num_threads(1)
    ppo_cfg = dict(cfg['ppo'])
    ppo_cfg.update((cfg.get('task_overrides') or {}).get('one_obstacle', {}))
    # the run: from building the env's normalisation and PPO to the saved policy (the scope
    # of origami-train's run, timed from its start to its checkpoint), learn() inside it
    r0, rc0 = time.perf_counter(), time.process_time()
    vec = VecNormalize(NullVecEnv(), gamma=ppo_cfg['gamma'], **cfg['normalize'])
    model = PPO('MlpPolicy', vec, seed=0, device='cpu', verbose=0,
                **ppo_kwargs(ppo_cfg, cfg['policy']))
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(steps)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    with tempfile.TemporaryDirectory() as d:
        model.save(str(Path(d) / 'policy.zip'))
        vec.save(str(Path(d) / 'vecnormalize.pkl'))
    run_wall, run_cpu = time.perf_counter() - r0, time.process_time() - rc0
    return {'steps': steps, 'wall_s': wall, 'cpu_s': cpu, 'steps_per_s': steps / wall,
            'steps_per_cpu_s': steps / cpu, 'run_wall_s': run_wall, 'run_cpu_s': run_cpu,
            'run_steps_per_s': steps / run_wall, 'run_steps_per_cpu_s': steps / run_cpu}



@contextlib.contextmanager
def phase_timer(into: dict) -> Iterator[dict]:
    """Time SB3's ``collect_rollouts`` and ``PPO.train`` (wall and CPU s) into ``into``."""
    from stable_baselines3 import PPO  # noqa: PLC0415
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm  # noqa: PLC0415

    for k in ('rollout_s', 'rollout_cpu_s', 'update_s', 'update_cpu_s'):
        into.setdefault(k, 0.0)
    saved = [(OnPolicyAlgorithm, 'collect_rollouts'), (PPO, 'train')]
    originals = [getattr(c, n) for c, n in saved]

    def timed(f: Callable, key: str):
        def g(*a: Any, **kw: Any):
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                return f(*a, **kw)
            finally:
                into[key + '_s'] += time.perf_counter() - t0
                into[key + '_cpu_s'] += time.process_time() - c0
        return g

    OnPolicyAlgorithm.collect_rollouts = timed(originals[0], 'rollout')
    PPO.train = timed(originals[1], 'update')
    try:
        yield into
    finally:
        for (c, n), f in zip(saved, originals):
            setattr(c, n, f)


def update_normalised(res: dict) -> dict:
    """The CPU ratios with each side's CPU counted in units of its own PPO updates' CPU.

    The updates are the same work on both sides, so their CPU is a gauge of how fast the shared
    machine ran each side: when it runs one side 15 % slower than the other (it does, from one
    minute to the next), every phase of that side is slower alike and the plain ratio moves,
    while these stay. Equal to the plain ratios when both sides' updates took the same CPU.
    """
    tr, nu = res['phases']['training'], res['phases']['null']
    tu, nuu = tr['update_cpu_s'], nu['update_cpu_s']
    return {'ratio_to_null_ppo_cpu_update_normalised':
            (res['null_ppo']['cpu_s'] / nuu) / (res['cpu_s'] / tu),
            'ratio_loop_cpu_update_normalised':
            ((nu['rollout_cpu_s'] + nuu) / nuu) / ((tr['rollout_cpu_s'] + tu) / tu)}


FINAL_ONLY = 10 ** 9     # --checkpoint-every's default here: only the final checkpoint


def training_run(steps: int, checkpoint_every: int = FINAL_ONLY) -> tuple[dict, dict]:
    """``origami-train``'s run of ``steps`` steps, timed: (result fields, phases).

    ``checkpoint_every``: steps between periodic checkpoints (the default: none before the
    final one); 0: ``origami-train``'s own (config/training.yaml ``checkpoint_every``).
    """
    phases: dict = {}
    ck = [] if checkpoint_every == 0 else ['--checkpoint-every', str(checkpoint_every)]
    with tempfile.TemporaryDirectory() as d, phase_timer(phases):
        t0, c0 = time.perf_counter(), time.process_time()
        rc = train(['--task', 'one_obstacle', '--design', 'coopt', '--timesteps', str(steps),
                    '--out', str(Path(d) / 'ck'), '--n-envs', '64', '--n-steps', '128',
                    *ck, '--no-progress'])
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if rc:
        raise SystemExit(f'origami-train failed with status {rc}')
    return {'steps': steps, 'wall_s': wall, 'cpu_s': cpu, 'steps_per_s': steps / wall,
            'cpu_steps_per_s': steps / cpu}, phases


def warm_torch() -> None:
    """Build one torch optimiser: the first one imports torch's compiler stack.

    That takes 8 s on a loaded machine: process start-up, which whichever PPO comes first pays,
    so every run starts with it done.
    """
    import torch  # noqa: PLC0415
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--steps', type=int, default=65536)
    ap.add_argument('--out', default='out/bench_training.json')
    ap.add_argument('--no-null', dest='null', action='store_false',
                    help='skip the zero-cost-env PPO baseline')
    ap.add_argument('--rounds', type=int, default=0,
                    help='R >= 1: R rounds of one training and one null run, each in a fresh '
                         'process, ABBA (bench_training_rounds.py); 0: one pair in this process')
    ap.add_argument('--checkpoint-every', type=int, default=FINAL_ONLY,
                    help='the training side\'s periodic checkpoints, steps (default: only the '
                         'final one; 0: origami-train\'s default, config/training.yaml)')
    ap.add_argument('--side', choices=('training', 'null'), default=None,
                    help=argparse.SUPPRESS)     # one run of a round (the rounds' child process)
    args = ap.parse_args(argv)
    if args.rounds:
        from bench_training_rounds import rounds  # noqa: PLC0415
        return rounds(args.steps, args.rounds, args.out, args.checkpoint_every)
    warm_torch()
    if args.side is not None:   # one run of a round: its fields and phases as JSON
        load0 = os.getloadavg()
        if args.side == 'training':
            res, ph = training_run(args.steps, args.checkpoint_every)
        else:
            ph = {}
            with phase_timer(ph):
                res = null_ppo_steps_per_s(args.steps)
        write_report({**res, 'phases': ph, 'load_avg_before': load0,
                      'load_avg': os.getloadavg()}, args.out)
        return 0
    load0 = os.getloadavg()
    res, tr = training_run(args.steps, args.checkpoint_every)
    wall = res['wall_s']
    phases = {'training': tr, 'null': {}}
    res['phases'] = phases
    res.update({'projected_4M_hours': 4e6 / (args.steps / wall) / 3600,
                'cores': os.cpu_count(), 'load_avg': os.getloadavg(),
                'includes': 'process start-up, JIT cache load, final checkpoint',
                'checkpoint_every': args.checkpoint_every,
                'load_avg_before': load0})
    if args.null:
        with phase_timer(phases['null']):
            res['null_ppo'] = null_ppo_steps_per_s(args.steps)
        res['ratio_to_null_ppo'] = res['steps_per_s'] / res['null_ppo']['steps_per_s']
        res['ratio_to_null_ppo_cpu'] = res['cpu_steps_per_s'] / res['null_ppo']['steps_per_cpu_s']
        # the same scope on both sides: PPO built, learnt and its checkpoint saved
        res['ratio_run'] = res['steps_per_s'] / res['null_ppo']['run_steps_per_s']
        res['ratio_run_cpu'] = res['cpu_steps_per_s'] / res['null_ppo']['run_steps_per_cpu_s']
        res['load_avg'] = os.getloadavg()
        tr, nu = phases['training'], phases['null']
        res['ratio_loop'] = ((nu['rollout_s'] + nu['update_s'])
                             / (tr['rollout_s'] + tr['update_s']))
        res['ratio_loop_cpu'] = ((nu['rollout_cpu_s'] + nu['update_cpu_s'])
                                 / (tr['rollout_cpu_s'] + tr['update_cpu_s']))
        res.update(update_normalised(res))
    res['phases'] = phases
    print(f"{'steps':>10s} {'wall s':>8s} {'steps/s':>9s} {'4 M steps (h)':>14s}")
    print(f"{args.steps:10d} {wall:8.1f} {res['steps_per_s']:9.0f} "
          f"{res['projected_4M_hours']:14.2f}")
    if args.null:
        print(f"null-env PPO, same settings: {res['null_ppo']['steps_per_s']:.0f} steps/s; "
              f"training / null: {res['ratio_to_null_ppo']:.2f} (wall), "
              f"{res['ratio_to_null_ppo_cpu']:.2f} (CPU time)")
        print(f"  the same scope (null: PPO built, learnt, policy and normalisation saved): "
              f"{res['ratio_run']:.2f} (wall), {res['ratio_run_cpu']:.2f} (CPU time)")
        for name, ph in phases.items():
            print(f"  {name:8s} rollouts {ph['rollout_s']:6.1f} s "
                  f"({ph['rollout_cpu_s']:5.1f} CPU), updates {ph['update_s']:6.1f} s "
                  f"({ph['update_cpu_s']:5.1f} CPU)")
        print(f"  rollouts + updates only, null / training: {res['ratio_loop']:.2f} (wall), "
              f"{res['ratio_loop_cpu']:.2f} (CPU time)")
        print(f"  update-normalised (each side in units of its own update CPU): whole run "
              f"{res['ratio_to_null_ppo_cpu_update_normalised']:.2f}, rollouts + updates "
              f"{res['ratio_loop_cpu_update_normalised']:.2f}")
    print(f"machine: {res['cores']} cores, load {load0[0]:.2f} -> {res['load_avg'][0]:.2f}")
    write_report(res, args.out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
