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
import copy
import csv
import inspect
import json
import shlex
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.vec_env import VecNormalize

from origami_ros.coopt import DesignDistribution
from origami_ros.coopt.callbacks import (
    CoOptCallback,
    DemoAnchor,
    EntropySchedule,
    EpisodeLog,
    EvalHistory,
    LogStdBound,
    PeriodicCheckpoint,
    linear_schedule,
)
from origami_ros.coopt.checkpoint import is_complete, recover, write_atomic
from origami_ros.coopt.numpy_policy import EXPORT_NAME, export_policy, source_hash
from origami_ros.coopt.warm_start import (
    behaviour_clone,
    demonstrations,
    freeze_obs_stats,
    model_warm_start,
)
from origami_ros.envs.core import ReachCore
from origami_ros.envs.randomisation import Randomisation
from origami_ros.envs.tasks import design, observation_size, task_names
from origami_ros.envs.vec_env import OrigamiReachVecEnv
from origami_ros.evaluation.rollout import evaluate_batch
from origami_ros.files import write_json
from origami_ros.locate import load_config


def is_coopt(method: str) -> bool:
    """``coopt`` (the paper's) or a variant ``coopt_<name>`` of config/training.yaml."""
    return method == 'coopt' or method.startswith('coopt_')


CURVE_HEADER = ['timesteps', 'mean_return', 'train_success_rate_stochastic',
                'mean_final_distance_mm', 'episodes']


def _parse(argv):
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


def training_config(args) -> dict:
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


def _design_arg(spec: str, n_modules: int):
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


def any_goal_setup(args, venv) -> dict | None:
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


def plot_curve(rows, path: Path, title: str, evals: list[dict] | None = None) -> None:
    """Training curve (PNG): mean return, and the success of both kinds, clearly labelled.

    Args:
        rows: curve rows (timesteps, mean return, stochastic training success, distance, episodes).
        path: output file.
        title: figure title.
        evals: deterministic evaluation rows (``timesteps``, ``success``, ``dr_success``...).
    """
    import matplotlib  # noqa: PLC0415 - lazy: plotting only at checkpoints
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415 - after the backend is chosen
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 3.5))
    if rows:
        a = np.asarray(rows, dtype=float)
        ax.plot(a[:, 0], a[:, 1], lw=1.2)
        ax2.plot(a[:, 0], a[:, 2], lw=1.0, color='0.6',
                 label='training episodes (stochastic policy, sampled designs)')
    if evals:
        t = [e['timesteps'] for e in evals]
        ax2.plot(t, [float(e['success']) for e in evals], 'o-', ms=3, lw=1.0,
                 label='deterministic eval, exact final design')
        if 'dr_success' in evals[0]:
            ax2.plot(t, [e['dr_success'] for e in evals], 's-', ms=3, lw=1.0,
                     label='deterministic eval, randomised arm')
    for a_ in (ax, ax2):
        a_.set_xlabel('environment steps')
        a_.grid(alpha=0.3)
    ax.set_ylabel('mean episode return')
    ax2.set_ylabel('success')
    ax2.set_ylim(-0.05, 1.05)
    ax2.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _read_evals(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with open(path) as f:
        return [{k: (float(v) if k != 'timesteps' else int(float(v))) for k, v in r.items()}
                for r in csv.DictReader(f)]


def _write_rows_csv(path: Path, rows: list[dict]) -> None:
    keys = list(rows[0]) if rows else ['timesteps']
    with open(path, 'w', newline='') as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``origami-train``: train, checkpoint, evaluate; 0 when done."""
    args = _parse(argv)


    torch.set_num_threads(1)
    out = Path(args.out)
    recover(out)
    cfg = training_config(args)
    ppo_cfg, pol_cfg = cfg['ppo'], cfg['policy']
    fixed = _design_arg(args.design, args.n_modules)
    rnd = Randomisation.from_config(cfg.get('randomisation'))
    safety = cfg.get('safety') or {}
    existing = is_complete(out)
    if args.extend and not existing:
        raise SystemExit(f'--extend: no complete checkpoint in {out} to extend')
    resumed = (args.resume or args.extend) and existing
    history = []
    if resumed:
        prev_cfg = yaml.safe_load((out / 'config.yaml').read_text())
        budget = int(prev_cfg['timesteps'])
        history = list(prev_cfg.get('history', []))
        if args.resume and args.timesteps != budget:
            raise SystemExit(f'--resume: {out} is a run of {budget} steps; --timesteps '
                             f'{args.timesteps} differs (use --extend to continue a run to a '
                             f'larger budget)')
        if args.extend and args.timesteps <= budget:
            raise SystemExit(f'--extend: --timesteps {args.timesteps} must exceed the run\'s '
                             f'budget {budget}')
        cfg = prev_cfg['training']          # the run keeps the settings it started with
        ppo_cfg, pol_cfg = cfg['ppo'], cfg['policy']
        rnd = Randomisation.from_config(cfg.get('randomisation'))
        safety = cfg.get('safety') or {}
    spec_kw = dict(randomisation=rnd, seed=args.seed,
                   safety_margin_mm=float(safety.get('margin_mm', 0.0)),
                   safety_cost=float(safety.get('cost', 0.0)))
    venv = OrigamiReachVecEnv(cfg['n_envs'], args.task, args.n_modules, stiffness=fixed,
                              **spec_kw)
    p = venv.core.model.params
    goal_lib = any_goal_setup(args, venv)
    dist = None
    method_cfg = {}
    if fixed is None and goal_lib is None and args.design != 'coopt':
        if not isinstance(cfg.get(args.design), dict):
            raise SystemExit(f'--design {args.design}: no such co-optimisation variant in '
                             'config/training.yaml')
        method_cfg = cfg[args.design]
    if fixed is None and goal_lib is None:
        cc = {**cfg['coopt'], **{k: v for k, v in method_cfg.items()
                                 if k not in ('warm_start', 'demo_start')}}
        dist = DesignDistribution(3 * args.n_modules, p.s_min, p.s_max, mean0=cc['mean0'],
                                  std0=cc['std0'], lr=cc['lr'], seed=args.seed)
    log = EpisodeLog()
    evals: list[dict] = []
    warm_report = None
    demo_data = None        # (observations, actions) of the model demonstrations (coopt_mb*)
    if resumed:
        vec = VecNormalize.load(str(out / 'vecnormalize.pkl'), venv)
        vec.training = True
        model = PPO.load(str(out / 'policy.zip'), env=vec, device='cpu')
        model.tensorboard_log = str(out / 'tensorboard')   # not where it was first trained
        venv.seed(args.seed + int(model.num_timesteps))
        with open(out / 'curve.csv') as f:
            log.rows = [(int(float(r[0])), float(r[1]), float(r[2]), float(r[3]), int(float(r[4])))
                        for r in list(csv.reader(f))[1:]]
        evals = _read_evals(out / 'evals.csv')
        if dist is not None:
            dist.load_state_dict(torch.load(out / 'coopt_state.pt', weights_only=False))
        if (out / 'warm_start.json').is_file():
            warm_report = json.loads((out / 'warm_start.json').read_text())
            pairs = warm_report.get('demo_pairs') or {}
            if (method_cfg.get('demo_start') or {}).get('anchor') and pairs.get('stiffness'):
                # the same demonstrations again (same pairs, same randomisation seed)
                core = ReachCore(venv.spec_task, len(pairs['stiffness']), model=venv.core.model,
                                 randomisation=rnd, seed=args.seed + 1)
                demo_data = demonstrations(core, pairs, venv.spec_task.action_max_mm)
        what = 'extending' if args.extend else 'resuming'
        print(f'{what} {out} at {model.num_timesteps} steps', flush=True)
    else:
        vec = VecNormalize(venv, gamma=ppo_cfg['gamma'], **cfg['normalize'])
        model = PPO('MlpPolicy', vec, tensorboard_log=str(out / 'tensorboard'), seed=args.seed,
                    device='cpu', verbose=0, **ppo_kwargs(ppo_cfg, pol_cfg))
        demo = (cfg.get('library') or {}).get('demo_start') if goal_lib is not None else None
        if demo:
            from origami_ros.design.rollout import library_demonstrations  # noqa: PLC0415
            t0 = time.time()
            n_demo = int(demo.get('episodes', 512))
            core = ReachCore(venv.spec_task, n_demo, model=venv.core.model, randomisation=rnd,
                             seed=args.seed + 1)
            obs, acts = library_demonstrations(core, goal_lib['library'], n_demo, args.seed + 1)
            mse = behaviour_clone(model, vec, obs, acts, epochs=int(demo.get('epochs', 30)),
                                  lr=float(demo.get('lr', 1e-3)), seed=args.seed)
            warm_report = {'demo_start': {'episodes': n_demo, 'samples': int(len(obs)),
                                          'mse': mse, 'wall_s': round(time.time() - t0, 2)}}
            print(f'policy start from {n_demo} plan demonstrations: MSE {mse:.4f} '
                  f'({time.time() - t0:.1f} s)', flush=True)
        if dist is not None and method_cfg.get('warm_start'):
            t0 = time.time()
            warm_report = model_warm_start(dist, venv.spec_task, venv.core.model, seed=args.seed,
                                           margin_mm=float(safety.get('margin_mm', p.clearance)),
                                           **method_cfg['warm_start'])
            warm_report['wall_s'] = round(time.time() - t0, 2)
            print(f'model warm start: best {warm_report["best_score_mm"]:.2f} mm, design std '
                  f'{np.mean(warm_report["std"]):.3f} ({warm_report["wall_s"]:.1f} s)', flush=True)
            demo = method_cfg.get('demo_start')
            n_pairs = len(warm_report['demo_pairs']['stiffness'])
            if demo and n_pairs:
                t0 = time.time()
                core = ReachCore(venv.spec_task, n_pairs, model=venv.core.model, randomisation=rnd,
                                 seed=args.seed + 1)
                obs, acts = demonstrations(core, warm_report['demo_pairs'],
                                           venv.spec_task.action_max_mm)
                mse = behaviour_clone(model, vec, obs, acts, epochs=int(demo.get('epochs', 30)),
                                      lr=float(demo.get('lr', 1e-3)), seed=args.seed)
                warm_report['demo_start'] = {'pairs': n_pairs, 'samples': int(len(obs)),
                                             'mse': mse, 'wall_s': round(time.time() - t0, 2)}
                if demo.get('freeze_obs_norm'):
                    freeze_obs_stats(vec)
                    warm_report['demo_start']['obs_norm'] = 'frozen at the demonstrations'
                demo_data = (obs, acts)
                print(f'policy start from {n_pairs} model demonstrations: MSE {mse:.4f} '
                      f'({time.time() - t0:.1f} s)', flush=True)
    if args.extend:
        history.append({'extended_from': int(model.num_timesteps), 'to': int(args.timesteps),
                        'note': 'schedules re-planned over the new budget'})
    argv_used = sys.argv[1:] if argv is None else argv
    command = 'origami-train ' + ' '.join(shlex.quote(a) for a in argv_used)
    if resumed and (out / 'command.txt').is_file():
        # keep the history: the commands that made the checkpoint, oldest first
        command = (out / 'command.txt').read_text().rstrip('\n') + '\n' + command
    run_config = {'task': args.task, 'design': args.design, 'n_modules': args.n_modules,
                  'seed': args.seed, 'timesteps': args.timesteps, 'history': history,
                  'training': cfg,
                  'model': {k: v for k, v in vars(p).items() if k != 'solver'}}
    spec = venv.spec_task
    ev_cfg = cfg.get('evaluation') or {}

    def final_design():
        if goal_lib is not None:   # per-goal designs; the one planned for the task's own goal
            S = goal_lib['default_design']
            return S, S, np.zeros_like(S)
        if dist is None:
            return fixed, fixed, np.zeros_like(fixed)
        return dist.mode(), dist.to_stiffness(dist.mean_np), dist.std

    def act(o):
        return model.predict(vec.normalize_obs(o), deterministic=True)[0]

    def evaluate_now() -> dict:
        if goal_lib is not None:   # any goal: 64 library entries, exact and randomised arms
            from origami_ros.design.rollout import evaluate_library  # noqa: PLC0415
            seed = int(ev_cfg.get('seed', 1000))
            ex = evaluate_library(act, goal_lib['library'], spec, 64, seed)
            row = {'success': float(ex['success'].mean()),
                   'final_distance_mm': float(np.median(ex['final_distance_mm'])),
                   'collided': float(ex['collided'].mean())}
            if rnd is not None:
                r = evaluate_library(act, goal_lib['library'], spec, 64, seed, randomisation=rnd)
                row.update(dr_success=float(r['success'].mean()),
                           dr_collision=float(r['collided'].mean()),
                           dr_median_distance_mm=float(np.median(r['final_distance_mm'])))
            return row
        S = final_design()[0]
        ex = evaluate_batch(act, spec, S, 1)
        row = {'success': float(ex['success'][0]),
               'final_distance_mm': float(ex['final_distance_mm'][0]),
               'collided': float(ex['collided'][0])}
        k = int(ev_cfg.get('randomised_episodes', 0))
        if rnd is not None and k > 0:
            r = evaluate_batch(act, spec, S, k, randomisation=rnd,
                               seed=int(ev_cfg.get('seed', 1000)))
            row.update(dr_success=float(r['success'].mean()),
                       dr_collision=float(r['collided'].mean()),
                       dr_median_distance_mm=float(np.median(r['final_distance_mm'])))
        return row

    def design_json(steps: int) -> dict:
        S, mean, std = final_design()
        return {'stiffness': [float(x) for x in S], 'mean': [float(x) for x in mean],
                'std': [float(x) for x in std],
                'std_normalised': True if dist is not None else None,
                'task': args.task, 'n_modules': args.n_modules,
                'obs_size': observation_size(args.n_modules),
                'design_spec': args.design, 'timesteps': int(steps),
                **(goal_lib['design_info'] if goal_lib is not None else {})}

    def snapshot(steps: int) -> None:
        d = out / 'history' / f'step_{steps:09d}'
        tmp = d.with_name(d.name + '.tmp')
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        model.save(str(tmp / 'policy.zip'))
        vec.save(str(tmp / 'vecnormalize.pkl'))
        write_json(tmp / 'design.json', design_json(steps))
        shutil.rmtree(d, ignore_errors=True)
        tmp.rename(d)

    def save():
        t0 = time.time()

        def writer(d: Path):
            model.save(str(d / 'policy.zip'))
            vec.save(str(d / 'vecnormalize.pkl'))
            # the deployed policy without torch (policy_node; docs/deployment.md)
            export_policy(model, vec, d / EXPORT_NAME, source_hash(d))
            write_json(d / 'design.json', design_json(model.num_timesteps))
            if goal_lib is not None:
                shutil.copyfile(args.goal_library, d / 'goal_library.npz')
            (d / 'config.yaml').write_text(yaml.safe_dump(run_config, sort_keys=False))
            (d / 'command.txt').write_text(command + '\n')
            with open(d / 'curve.csv', 'w', newline='') as f:
                w = csv.writer(f)
                w.writerow(CURVE_HEADER)
                w.writerows(log.rows)
            _write_rows_csv(d / 'evals.csv', evals)
            plot_curve(log.rows, d / 'curve.png', f'{args.task} / {args.design}', evals)
            if dist is not None:
                torch.save(dist.state_dict(), d / 'coopt_state.pt')
            if warm_report is not None:
                write_json(d / 'warm_start.json', warm_report)
            write_json(d / 'manifest.json', {'timesteps': int(model.num_timesteps),
                                             'files': sorted(x.name for x in d.iterdir())})
        write_atomic(out, writer)
        print(f'checkpoint {out} at {model.num_timesteps} steps ({time.time() - t0:.1f}s)',
              flush=True)

    ent = ppo_cfg['ent_coef']
    ent = ent if isinstance(ent, (list, tuple)) else [ent, ent]
    callbacks = [log, EntropySchedule(float(ent[0]), float(ent[1]), args.timesteps)]
    bounds = pol_cfg.get('log_std_bounds')
    if bounds:
        callbacks.append(LogStdBound(float(bounds[0]), float(bounds[1])))
    if dist is not None:
        callbacks.append(CoOptCallback(dist, log))
    anchor = (method_cfg.get('demo_start') or {}).get('anchor')
    if anchor and demo_data is not None:
        callbacks.append(DemoAnchor(vec, *demo_data, lr=float(anchor['lr']),
                                    decay_steps=int(float(anchor['decay']) * args.timesteps),
                                    epochs=int(anchor.get('epochs', 1)), seed=args.seed))
    if ev_cfg.get('every'):
        callbacks.append(EvalHistory(int(ev_cfg['every']), evaluate_now, evals,
                                     int(ev_cfg.get('snapshot_every', 0)), snapshot))
    callbacks.append(PeriodicCheckpoint(cfg['checkpoint_every'], save))
    remaining = args.timesteps - model.num_timesteps
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=CallbackList(callbacks),
                    reset_num_timesteps=not resumed, progress_bar=not args.no_progress,
                    tb_log_name='ppo')
    if not evals or evals[-1]['timesteps'] != model.num_timesteps:
        evals.append({'timesteps': int(model.num_timesteps), **evaluate_now()})
    save()
    S, _, _ = final_design()
    print(json.dumps({'out': str(out), 'timesteps': int(model.num_timesteps),
                      'final_stiffness': [round(float(x), 4) for x in S],
                      'final_eval': evals[-1],
                      'last_curve_row': list(log.rows[-1]) if log.rows else None}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
