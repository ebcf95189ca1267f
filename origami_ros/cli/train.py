"""``origami-train``: PPO on a reaching task with co-optimised or fixed stiffness.

    origami-train --task one_obstacle --design coopt_mb --timesteps 4000000 --seed 0 --out DIR

``--design``: ``coopt`` (the paper's co-optimisation of the Gaussian design distribution with the
policy), ``coopt_mb`` (the improved variant: the same, started from a model-based search for
designs that can reach the goal, and with the policy fitted first to the model's
demonstrations, :mod:`origami_ros.coopt.warm_start`), any other ``coopt_<name>`` variant block
of config/training.yaml (``coopt_ws``: design warm start only, the ablation; ``coopt_mb_steady``:
``coopt_mb`` with the observation statistics frozen at the demonstrations, a 10x smaller
design step and a decaying behaviour-cloning anchor), ``S1`` / ``S4`` (the
paper's sets, extended to N modules), ``fixed:<comma list>``, or ``library`` with
``--goal-library FILE`` (the any-goal controller: every episode draws a goal, its planned design
and the plan hint from the file, see :mod:`origami_ros.envs.goals`).

Settings come from ``config/training.yaml`` (PPO, policy, co-optimisation, domain randomisation,
safety margin, evaluation); ``--set KEY=VALUE`` overrides any of them by dotted path (YAML value),
e.g. ``--set randomisation.enabled=false --set ppo.n_epochs=5``.

Writes a checkpoint directory (see :mod:`origami_ros.coopt.checkpoint`) every
``checkpoint_every`` steps and at the end, plus ``evals.csv`` (a deterministic evaluation every
``evaluation.every`` steps, kept for the whole run) and ``history/step_<N>/`` policy snapshots.

- ``--resume`` continues an interrupted run from its checkpoint with the *same* ``--timesteps``:
  the learning-rate and entropy schedules continue where the run stood (they are functions of
  the step count over the run's budget). A different budget is refused.
- ``--extend`` continues a (finished) run to a larger ``--timesteps``. The schedules are then
  re-planned over the new budget as if it had been the budget from the start (so the learning
  rate jumps back up from ~0); ``config.yaml`` records the extension, and such a run is not an
  uninterrupted run of the new budget.
"""
from __future__ import annotations

import argparse
import json
import sys

import torch

from origami_ros.cli.train_config import is_coopt, ppo_kwargs
from origami_ros.cli.train_run import TrainingRun
from origami_ros.envs.tasks import task_names

# the configuration helpers' public names, as before the split (tools import them from here)
__all__ = ['main', 'is_coopt', 'ppo_kwargs']


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog='origami-train', description=__doc__.split('\n')[0])
    p.add_argument('--task', required=True, choices=task_names())
    p.add_argument('--design', required=True,
                   help='coopt | coopt_mb | S1 | S4 | fixed:<comma list of 3N stiffnesses>')
    p.add_argument('--timesteps', type=int, required=True,
                   help='total environment steps (the budget)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--out', required=True, help='checkpoint directory')
    p.add_argument('--n-modules', type=int, default=5)
    p.add_argument('--n-envs', type=int, default=None, help='override config n_envs')
    p.add_argument('--n-steps', type=int, default=None, help='override ppo.n_steps')
    p.add_argument('--checkpoint-every', type=int, default=None)
    p.add_argument('--design-lr', type=float, default=None,
                   help='override the design distribution\'s Adam learning rate '
                        '(coopt.lr / coopt_mb.lr)')
    p.add_argument('--goal-library', default=None,
                   help='with --design library: goals, planned designs and hints (.npz)')
    p.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                   help='override a config/training.yaml entry by dotted path (YAML value); '
                        'repeatable')
    g = p.add_mutually_exclusive_group()
    g.add_argument('--resume', action='store_true',
                   help='continue an interrupted run in --out (same --timesteps); '
                        'fresh start if none')
    g.add_argument('--extend', action='store_true',
                   help='continue a run in --out to a larger --timesteps (schedules re-planned)')
    p.add_argument('--no-progress', action='store_true')
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``origami-train``: train, checkpoint, evaluate; 0 when done."""
    args = _parse(argv)
    torch.set_num_threads(1)
    run = TrainingRun(args, argv)
    print(json.dumps(run.learn()), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
