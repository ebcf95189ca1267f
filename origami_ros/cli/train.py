"""``origami-train``: PPO on a reaching task with co-optimised or fixed stiffness.

    origami-train --task one_obstacle --design coopt --timesteps 4000000 --seed 0 --out DIR

``--design``: ``coopt`` (co-optimise the Gaussian design distribution with the policy),
``S1`` / ``S4`` (the paper's sets, extended to N modules), ``fixed:<comma list>``, or
``library`` with ``--goal-library FILE`` (the any-goal controller: every episode draws a goal,
its planned design and the plan hint from the file, see :mod:`origami_ros.envs.goals`).
Writes a checkpoint directory (see :mod:`origami_ros.coopt.checkpoint`) every
``checkpoint_every`` steps and at the end; ``--resume`` continues a run from its checkpoint
(same command, larger or equal ``--timesteps``: the total budget).
"""
from __future__ import annotations

import argparse
import copy
import csv
import json
import shlex
import shutil
import sys
import time
from pathlib import Path

import numpy as np


def _parse(argv):
    p = argparse.ArgumentParser(prog='origami-train', description=__doc__.split('\n')[0])
    p.add_argument('--task', required=True, choices=['reach', 'one_obstacle', 'two_obstacles'])
    p.add_argument('--design', required=True, help='coopt | S1 | S4 | fixed:<comma list of 3N stiffnesses>')
    p.add_argument('--timesteps', type=int, required=True, help='total environment steps')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--out', required=True, help='checkpoint directory')
    p.add_argument('--n-modules', type=int, default=5)
    p.add_argument('--n-envs', type=int, default=None, help='override config/training.yaml ppo.n_envs')
    p.add_argument('--n-steps', type=int, default=None, help='override ppo.n_steps')
    p.add_argument('--checkpoint-every', type=int, default=None)
    p.add_argument('--design-lr', type=float, default=None, help='override coopt.lr (Adam step of the design distribution)')
    p.add_argument('--resume', action='store_true', help='continue from the checkpoint in --out')
    p.add_argument('--goal-library', default=None,
                   help='with --design library: goals, planned designs and hints (.npz)')
    p.add_argument('--no-progress', action='store_true')
    return p.parse_args(argv)


def _training_config(args) -> dict:
    from origami_ros.paths import load_config
    cfg = copy.deepcopy(load_config('training'))
    ppo = cfg['ppo']
    ppo.update(cfg.get('task_overrides', {}).get(args.task, {}))
    if args.n_envs:
        ppo['n_envs'] = args.n_envs
    if args.n_steps:
        ppo['n_steps'] = args.n_steps
    if args.checkpoint_every:
        cfg['checkpoint_every'] = args.checkpoint_every
    if args.design_lr:
        cfg['coopt']['lr'] = args.design_lr
    cfg.pop('task_overrides', None)
    return cfg


def _design_arg(spec: str, n_modules: int):
    from origami_ros.envs.tasks import design
    if spec in ('coopt', 'library'):
        return None
    if spec.startswith('fixed:'):
        try:
            vals = [float(v) for v in spec[len('fixed:'):].split(',')]
        except ValueError:
            raise SystemExit(f'--design {spec}: expected fixed:<comma separated numbers>')
        return design(vals, n_modules)
    return design(spec, n_modules)


def any_goal_setup(args, venv) -> dict | None:
    """``--design library``: goal sampler on ``venv``; design.json entries; None otherwise.

    Raises:
        SystemExit: ``--goal-library`` missing, unreadable or for another task / arm.
    """
    if args.design != 'library':
        if args.goal_library:
            raise SystemExit('--goal-library needs --design library')
        return None
    from origami_ros.design import plan_reach
    from origami_ros.envs.goals import HINT_SIZE, GoalLibrary
    from origami_ros.envs.tasks import observation_size
    if not args.goal_library:
        raise SystemExit('--design library needs --goal-library FILE (python -m origami_ros.design.goal_library)')
    try:
        lib = GoalLibrary.load(args.goal_library)
    except (OSError, KeyError, ValueError) as e:
        raise SystemExit(f'--goal-library {args.goal_library}: cannot read it ({e})') from None
    if lib.task != args.task:
        raise SystemExit(f'--goal-library {args.goal_library} is for task {lib.task!r}, not {args.task!r}')
    venv.set_goal_sampler(lib, seed=args.seed)
    plan = plan_reach(venv.spec_task.goal, venv.spec_task, seed=args.seed)
    S = plan.stiffness
    info = {'any_goal': True, 'goal_library': 'goal_library.npz', 'goal_library_size': len(lib),
            'hint_size': HINT_SIZE, 'obs_size': observation_size(args.n_modules) + HINT_SIZE,
            'stiffness_note': 'design planned for the task goal; any-goal runs plan one per goal'}
    return {'library': lib, 'default_design': S, 'design_info': info}


def plot_curve(rows, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.5))
    if rows:
        a = np.asarray(rows, dtype=float)
        ax.plot(a[:, 0], a[:, 1], lw=1.2)
    ax.set_xlabel('environment steps')
    ax.set_ylabel('mean episode return')
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    args = _parse(argv)
    import torch
    import yaml
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.vec_env import VecNormalize

    from origami_ros.coopt import DesignDistribution
    from origami_ros.coopt.callbacks import (CoOptCallback, EntropySchedule, EpisodeLog, PeriodicCheckpoint,
                                             linear_schedule)
    from origami_ros.coopt.checkpoint import is_complete, recover, write_atomic, write_json
    from origami_ros.envs.tasks import observation_size
    from origami_ros.envs.vec_env import OrigamiReachVecEnv

    torch.set_num_threads(1)
    out = Path(args.out)
    recover(out)
    cfg = _training_config(args)
    ppo_cfg = cfg['ppo']
    fixed = _design_arg(args.design, args.n_modules)
    venv = OrigamiReachVecEnv(ppo_cfg['n_envs'], args.task, args.n_modules, stiffness=fixed)
    p = venv.core.model.params
    goal_lib = any_goal_setup(args, venv)
    dist = None
    if fixed is None and goal_lib is None:
        cc = cfg['coopt']
        dist = DesignDistribution(3 * args.n_modules, p.s_min, p.s_max, mean0=cc['mean0'], std0=cc['std0'],
                                  lr=cc['lr'], seed=args.seed)
    log = EpisodeLog()
    resumed = args.resume and is_complete(out)
    if resumed:
        vec = VecNormalize.load(str(out / 'vecnormalize.pkl'), venv)
        vec.training = True
        model = PPO.load(str(out / 'policy.zip'), env=vec, device='cpu')
        with open(out / 'curve.csv') as f:
            log.rows = [(int(float(r[0])), float(r[1]), float(r[2]), float(r[3]), int(float(r[4])))
                        for r in list(csv.reader(f))[1:]]
        if dist is not None:
            dist.load_state_dict(torch.load(out / 'coopt_state.pt', weights_only=False))
        print(f'resuming {out} at {model.num_timesteps} steps', flush=True)
    else:
        vec = VecNormalize(venv, gamma=ppo_cfg['gamma'], **cfg['normalize'])
        lr0, lr1 = ppo_cfg['learning_rate']
        model = PPO('MlpPolicy', vec, learning_rate=linear_schedule(lr0, lr1), n_steps=ppo_cfg['n_steps'],
                    batch_size=ppo_cfg['batch_size'], n_epochs=ppo_cfg['n_epochs'], gamma=ppo_cfg['gamma'],
                    gae_lambda=ppo_cfg['gae_lambda'], clip_range=ppo_cfg['clip_range'],
                    ent_coef=ppo_cfg['ent_coef'][0], vf_coef=ppo_cfg['vf_coef'],
                    max_grad_norm=ppo_cfg['max_grad_norm'],
                    policy_kwargs=dict(net_arch=dict(pi=list(ppo_cfg['net_arch']), vf=list(ppo_cfg['net_arch'])),
                                       activation_fn=torch.nn.ReLU),
                    tensorboard_log=str(out / 'tensorboard'), seed=args.seed, device='cpu', verbose=0)
    command = 'origami-train ' + ' '.join(shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    if resumed and (out / 'command.txt').is_file():
        # keep the history: the commands that made the checkpoint, oldest first
        command = (out / 'command.txt').read_text().rstrip('\n') + '\n' + command
    run_config = {'task': args.task, 'design': args.design, 'n_modules': args.n_modules, 'seed': args.seed,
                  'timesteps': args.timesteps, 'training': cfg,
                  'model': {k: v for k, v in vars(p).items() if k != 'solver'}}

    def final_design():
        if goal_lib is not None:   # per-goal designs; the one planned for the task's own goal
            S = goal_lib['default_design']
            return S, S, np.zeros_like(S)
        if dist is None:
            return fixed, fixed, np.zeros_like(fixed)
        return dist.mode(), dist.to_stiffness(dist.mean_np), dist.std

    def save():
        S, mean, std = final_design()
        t0 = time.time()

        def writer(d: Path):
            model.save(str(d / 'policy.zip'))
            vec.save(str(d / 'vecnormalize.pkl'))
            write_json(d / 'design.json', {
                'stiffness': [float(x) for x in S], 'mean': [float(x) for x in mean],
                'std': [float(x) for x in std], 'std_normalised': True if dist is not None else None,
                'task': args.task, 'n_modules': args.n_modules, 'obs_size': observation_size(args.n_modules),
                'design_spec': args.design, 'timesteps': int(model.num_timesteps),
                **(goal_lib['design_info'] if goal_lib is not None else {})})
            if goal_lib is not None:
                shutil.copyfile(args.goal_library, d / 'goal_library.npz')
            (d / 'config.yaml').write_text(yaml.safe_dump(run_config, sort_keys=False))
            (d / 'command.txt').write_text(command + '\n')
            with open(d / 'curve.csv', 'w', newline='') as f:
                w = csv.writer(f)
                w.writerow(['timesteps', 'mean_return', 'success_rate', 'mean_final_distance_mm', 'episodes'])
                w.writerows(log.rows)
            plot_curve(log.rows, d / 'curve.png', f'{args.task} / {args.design}')
            if dist is not None:
                torch.save(dist.state_dict(), d / 'coopt_state.pt')
            write_json(d / 'manifest.json', {'timesteps': int(model.num_timesteps),
                                             'files': sorted(x.name for x in d.iterdir())})
        write_atomic(out, writer)
        print(f'checkpoint {out} at {model.num_timesteps} steps ({time.time() - t0:.1f}s)', flush=True)

    callbacks = [log]
    ent = ppo_cfg['ent_coef']
    callbacks.append(EntropySchedule(ent[0], ent[1], args.timesteps))
    if dist is not None:
        callbacks.append(CoOptCallback(dist, log))
    callbacks.append(PeriodicCheckpoint(cfg['checkpoint_every'], save))
    remaining = args.timesteps - model.num_timesteps
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=CallbackList(callbacks),
                    reset_num_timesteps=not resumed, progress_bar=not args.no_progress,
                    tb_log_name='ppo')
    save()
    S, _, _ = final_design()
    print(json.dumps({'out': str(out), 'timesteps': int(model.num_timesteps),
                      'final_stiffness': [round(float(x), 4) for x in S],
                      'last_curve_row': list(log.rows[-1]) if log.rows else None}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
