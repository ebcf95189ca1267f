"""``origami-train``'s configuration: ``config/training.yaml``, overrides, the design argument.

:func:`training_config` (the YAML, task overrides, ``--set`` and the command line),
:func:`ppo_kwargs` (SB3's ``PPO`` arguments), :func:`design_arg` (``--design``) and
:func:`any_goal_setup` (``--design library``).
"""
from __future__ import annotations

import argparse
import copy
import inspect

import numpy as np
import torch
import yaml
from stable_baselines3 import PPO

from origami_ros.coopt.callbacks import linear_schedule
from origami_ros.envs.tasks import design, observation_size
from origami_ros.envs.vec_env import OrigamiReachVecEnv
from origami_ros.locate import load_config

__all__ = ['is_coopt', 'apply_override', 'training_config', 'ppo_kwargs', 'design_arg',
           'any_goal_setup']


def is_coopt(method: str) -> bool:
    """``coopt`` (the paper's) or a variant ``coopt_<name>`` of config/training.yaml."""
    return method == 'coopt' or method.startswith('coopt_')


def apply_override(cfg: dict, item: str) -> None:
    """Set ``cfg[a][b]... = value`` from ``'a.b=value'`` (value parsed as YAML).

    Raises:
        SystemExit: malformed item or a path that does not exist in the configuration.
    """
    if '=' not in item:
        raise SystemExit(f'--set {item!r}: expected KEY=VALUE')
    key, val = item.split('=', 1)
    parts = key.split('.')
    node = cfg
    for k in parts[:-1]:
        if not isinstance(node.get(k), dict):
            raise SystemExit(f'--set {key}: {k!r} is not a section of config/training.yaml')
        node = node[k]
    if parts[-1] not in node:
        raise SystemExit(f'--set {key}: no such entry; known here: {sorted(node)}')
    node[parts[-1]] = yaml.safe_load(val)


def training_config(args: argparse.Namespace) -> dict:
    """The run's configuration: config/training.yaml, task overrides, then the command line."""
    cfg = copy.deepcopy(load_config('training'))
    cfg['ppo'].update(cfg.pop('task_overrides', {}).get(args.task, {}))
    for item in args.set:
        apply_override(cfg, item)
    if args.n_envs:
        cfg['n_envs'] = args.n_envs
    if args.n_steps:
        cfg['ppo']['n_steps'] = args.n_steps
    if args.checkpoint_every:
        cfg['checkpoint_every'] = args.checkpoint_every
    if args.design_lr:
        block = args.design if args.design in cfg and is_coopt(args.design) else 'coopt'
        cfg[block]['lr'] = args.design_lr
    return cfg


def ppo_kwargs(ppo_cfg: dict, policy_cfg: dict) -> dict:
    """Keyword arguments for SB3's ``PPO`` from the ``ppo`` and ``policy`` config blocks.

    Every ``ppo`` entry is passed by name (checked against ``PPO.__init__``'s signature);
    ``learning_rate`` may be ``[start, end]`` (linear decay) and ``ent_coef`` ``[start, end]``
    (its initial value here; :class:`~origami_ros.coopt.callbacks.EntropySchedule` decays it).

    Raises:
        SystemExit: an entry PPO does not take.
    """
    known = set(inspect.signature(PPO.__init__).parameters) - {'self', 'policy', 'env'}
    unknown = set(ppo_cfg) - known
    if unknown:
        raise SystemExit(f'config/training.yaml ppo: {sorted(unknown)} are not PPO arguments')
    kw = dict(ppo_cfg)
    lr = kw.get('learning_rate')
    if isinstance(lr, (list, tuple)):
        kw['learning_rate'] = linear_schedule(float(lr[0]), float(lr[1]))
    ent = kw.get('ent_coef')
    if isinstance(ent, (list, tuple)):
        kw['ent_coef'] = float(ent[0])
    arch = list(policy_cfg['net_arch'])
    activation = getattr(torch.nn, policy_cfg.get('activation', 'ReLU'))
    kw['policy_kwargs'] = dict(net_arch=dict(pi=arch, vf=arch), activation_fn=activation,
                               log_std_init=float(policy_cfg.get('log_std_init', 0.0)))
    return kw


def design_arg(spec: str, n_modules: int) -> np.ndarray | None:
    """The fixed design of ``--design`` (3N,), or None for a co-optimised or library run."""
    if is_coopt(spec) or spec == 'library':
        return None
    if spec.startswith('fixed:'):
        try:
            vals = [float(v) for v in spec[len('fixed:'):].split(',')]
        except ValueError:
            msg = f'--design {spec}: expected fixed:<comma separated numbers>'
            raise SystemExit(msg) from None
        return design(vals, n_modules)
    try:
        return design(spec, n_modules)
    except ValueError as e:
        raise SystemExit(f'--design {spec}: {e}') from None


def any_goal_setup(args: argparse.Namespace, venv: OrigamiReachVecEnv) -> dict | None:
    """``--design library``: goal sampler on ``venv``; design.json entries; None otherwise.

    Raises:
        SystemExit: ``--goal-library`` missing, unreadable or for another task / arm.
    """
    if args.design != 'library':
        if args.goal_library:
            raise SystemExit('--goal-library needs --design library')
        return None
    # lazy: the any-goal planner is only needed with --design library
    from origami_ros.design import plan_reach  # noqa: PLC0415
    from origami_ros.envs.goals import HINT_SIZE, GoalLibrary  # noqa: PLC0415
    if not args.goal_library:
        raise SystemExit('--design library needs --goal-library FILE '
                         '(python -m origami_ros.design.goal_library)')
    try:
        lib = GoalLibrary.load(args.goal_library)
    except (OSError, KeyError, ValueError) as e:
        raise SystemExit(f'--goal-library {args.goal_library}: cannot read it ({e})') from None
    if lib.task != args.task:
        raise SystemExit(f'--goal-library {args.goal_library} is for task {lib.task!r}, '
                         f'not {args.task!r}')
    venv.set_goal_sampler(lib, seed=args.seed)
    plan = plan_reach(venv.spec_task.goal, venv.spec_task, seed=args.seed)
    S = plan.stiffness
    info = {'any_goal': True, 'goal_library': 'goal_library.npz', 'goal_library_size': len(lib),
            'hint_size': HINT_SIZE, 'obs_size': observation_size(args.n_modules) + HINT_SIZE,
            'stiffness_note': 'design planned for the task goal; any-goal runs plan one per goal'}
    return {'library': lib, 'default_design': S, 'design_info': info}
