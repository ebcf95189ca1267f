"""One ``origami-train`` run: set up (or resume), warm-start, learn, checkpoint, evaluate.

:class:`TrainingRun` holds what ``origami-train``'s ``main`` used to keep in closures: the
environment, PPO and its normalisation, the design distribution (co-optimisation) or the goal
library (any goal), the curve and the evaluations, and writes the checkpoint directory
(:mod:`origami_ros.coopt.checkpoint`: :meth:`TrainingRun.save`) and its ``history/`` snapshots.
"""
from __future__ import annotations

import argparse
import csv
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

from origami_ros.cli.train_config import (
    any_goal_setup,
    design_arg,
    ppo_kwargs,
    training_config,
)
from origami_ros.coopt import DesignDistribution
from origami_ros.coopt.callbacks import (
    CoOptCallback,
    DemoAnchor,
    EntropySchedule,
    EpisodeLog,
    EvalHistory,
    LogStdBound,
    PeriodicCheckpoint,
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
from origami_ros.envs.tasks import observation_size
from origami_ros.envs.vec_env import OrigamiReachVecEnv
from origami_ros.evaluation.rollout import evaluate_batch
from origami_ros.files import write_json

__all__ = ['TrainingRun', 'CURVE_HEADER', 'plot_curve']

CURVE_HEADER = ['timesteps', 'mean_return', 'train_success_rate_stochastic',
                'mean_final_distance_mm', 'episodes']


class TrainingRun:
    """One run of ``origami-train`` (its module docstring says what the options do).

    Args:
        args: the parsed command line.
        argv: the command line as given (for ``command.txt``; None: ``sys.argv``).

    Raises:
        SystemExit: a refused option (the text says which).
    """

    def __init__(self, args: argparse.Namespace, argv: list[str] | None):
        self.args = args
        self.out = out = Path(args.out)
        recover(out)
        self.cfg = training_config(args)
        self.fixed = design_arg(args.design, args.n_modules)
        existing = is_complete(out)
        if args.extend and not existing:
            raise SystemExit(f'--extend: no complete checkpoint in {out} to extend')
        self.resumed = bool((args.resume or args.extend) and existing)
        self.history: list = []
        if self.resumed:
            self._previous_config()
        cfg = self.cfg
        self.ppo_cfg, self.pol_cfg = cfg['ppo'], cfg['policy']
        self.rnd = Randomisation.from_config(cfg.get('randomisation'))
        self.safety = cfg.get('safety') or {}
        self.venv = OrigamiReachVecEnv(
            cfg['n_envs'], args.task, args.n_modules, stiffness=self.fixed,
            randomisation=self.rnd, seed=args.seed,
            safety_margin_mm=float(self.safety.get('margin_mm', 0.0)),
            safety_cost=float(self.safety.get('cost', 0.0)))
        self.goal_lib = any_goal_setup(args, self.venv)
        self.method_cfg: dict = {}
        self.dist = self._design_distribution()
        self.log = EpisodeLog()
        self.evals: list[dict] = []
        self.warm_report: dict | None = None
        self.demo_data = None    # (observations, actions) of the model demonstrations (coopt_mb*)
        if self.resumed:
            self._resume()
        else:
            self._start()
        if args.extend:
            self.history.append({'extended_from': int(self.model.num_timesteps),
                                 'to': int(args.timesteps),
                                 'note': 'schedules re-planned over the new budget'})
        self.command = self._command(argv)

    # set-up -----------------------------------------------------------------------------
    def _previous_config(self) -> None:
        """A resumed or extended run keeps the settings it started with."""
        args = self.args
        prev_cfg = yaml.safe_load((self.out / 'config.yaml').read_text())
        budget = int(prev_cfg['timesteps'])
        self.history = list(prev_cfg.get('history', []))
        if args.resume and args.timesteps != budget:
            raise SystemExit(f'--resume: {self.out} is a run of {budget} steps; --timesteps '
                             f'{args.timesteps} differs (use --extend to continue a run to a '
                             f'larger budget)')
        if args.extend and args.timesteps <= budget:
            raise SystemExit(f'--extend: --timesteps {args.timesteps} must exceed the run\'s '
                             f'budget {budget}')
        self.cfg = prev_cfg['training']

    def _design_distribution(self) -> DesignDistribution | None:
        """The co-optimised design distribution (None: a fixed design or the goal library)."""
        args, cfg = self.args, self.cfg
        if self.fixed is not None or self.goal_lib is not None:
            return None
        if args.design != 'coopt':
            if not isinstance(cfg.get(args.design), dict):
                raise SystemExit(f'--design {args.design}: no such co-optimisation variant in '
                                 'config/training.yaml')
            self.method_cfg = cfg[args.design]
        cc = {**cfg['coopt'], **{k: v for k, v in self.method_cfg.items()
                                 if k not in ('warm_start', 'demo_start')}}
        p = self.venv.core.model.params
        return DesignDistribution(3 * args.n_modules, p.s_min, p.s_max, mean0=cc['mean0'],
                                  std0=cc['std0'], lr=cc['lr'], seed=args.seed)

    def _resume(self) -> None:
        out, args, venv = self.out, self.args, self.venv
        self.vec = VecNormalize.load(str(out / 'vecnormalize.pkl'), venv)
        self.vec.training = True
        self.model = PPO.load(str(out / 'policy.zip'), env=self.vec, device='cpu')
        self.model.tensorboard_log = str(out / 'tensorboard')   # not where it was first trained
        venv.seed(args.seed + int(self.model.num_timesteps))
        with open(out / 'curve.csv') as f:
            self.log.rows = [(int(float(r[0])), float(r[1]), float(r[2]), float(r[3]),
                              int(float(r[4]))) for r in list(csv.reader(f))[1:]]
        self.evals = _read_evals(out / 'evals.csv')
        if self.dist is not None:
            self.dist.load_state_dict(torch.load(out / 'coopt_state.pt', weights_only=False))
        if (out / 'warm_start.json').is_file():
            self.warm_report = json.loads((out / 'warm_start.json').read_text())
            pairs = self.warm_report.get('demo_pairs') or {}
            if (self.method_cfg.get('demo_start') or {}).get('anchor') and pairs.get('stiffness'):
                # the same demonstrations again (same pairs, same randomisation seed)
                core = self._demo_core(len(pairs['stiffness']))
                self.demo_data = demonstrations(core, pairs, venv.spec_task.action_max_mm)
        what = 'extending' if args.extend else 'resuming'
        print(f'{what} {out} at {self.model.num_timesteps} steps', flush=True)

    def _start(self) -> None:
        out, args = self.out, self.args
        self.vec = VecNormalize(self.venv, gamma=self.ppo_cfg['gamma'], **self.cfg['normalize'])
        self.model = PPO('MlpPolicy', self.vec, tensorboard_log=str(out / 'tensorboard'),
                         seed=args.seed, device='cpu', verbose=0,
                         **ppo_kwargs(self.ppo_cfg, self.pol_cfg))
        demo = (self.cfg.get('library') or {}).get('demo_start') if self.goal_lib else None
        if demo:
            from origami_ros.design.rollout import library_demonstrations  # noqa: PLC0415
            t0 = time.time()
            n_demo = int(demo.get('episodes', 512))
            obs, acts = library_demonstrations(self._demo_core(n_demo), self.goal_lib['library'],
                                               n_demo, args.seed + 1)
            self.warm_report = {'demo_start': self._clone(
                obs, acts, demo, t0, 'plan demonstrations', episodes=n_demo)}
        if self.dist is not None and self.method_cfg.get('warm_start'):
            self._model_warm_start()

    def _model_warm_start(self) -> None:
        """``coopt_mb*``: the model-based design search, then the policy cloned from it."""
        t0 = time.time()
        p = self.venv.core.model.params
        self.warm_report = rep = model_warm_start(
            self.dist, self.venv.spec_task, self.venv.core.model, seed=self.args.seed,
            margin_mm=float(self.safety.get('margin_mm', p.clearance)),
            **self.method_cfg['warm_start'])
        rep['wall_s'] = round(time.time() - t0, 2)
        print(f'model warm start: best {rep["best_score_mm"]:.2f} mm, design std '
              f'{np.mean(rep["std"]):.3f} ({rep["wall_s"]:.1f} s)', flush=True)
        demo = self.method_cfg.get('demo_start')
        n_pairs = len(rep['demo_pairs']['stiffness'])
        if demo and n_pairs:
            t0 = time.time()
            obs, acts = demonstrations(self._demo_core(n_pairs), rep['demo_pairs'],
                                       self.venv.spec_task.action_max_mm)
            rep['demo_start'] = self._clone(obs, acts, demo, t0, 'model demonstrations',
                                            pairs=n_pairs)
            if demo.get('freeze_obs_norm'):
                freeze_obs_stats(self.vec)
                rep['demo_start']['obs_norm'] = 'frozen at the demonstrations'
            self.demo_data = (obs, acts)

    def _demo_core(self, n: int) -> ReachCore:
        """A batch of ``n`` arms for demonstrations (the randomisation's seed + 1)."""
        return ReachCore(self.venv.spec_task, n, model=self.venv.core.model,
                         randomisation=self.rnd, seed=self.args.seed + 1)

    def _clone(self, obs: np.ndarray, acts: np.ndarray, demo: dict, t0: float, what: str,
               **counts: int) -> dict:
        """Behaviour cloning of the policy on demonstrations; its ``demo_start`` report.

        ``t0``: when making the demonstrations began (the report's ``wall_s`` counts both).
        """
        mse = behaviour_clone(self.model, self.vec, obs, acts, epochs=int(demo.get('epochs', 30)),
                              lr=float(demo.get('lr', 1e-3)), seed=self.args.seed)
        n = next(iter(counts.values()))
        print(f'policy start from {n} {what}: MSE {mse:.4f} ({time.time() - t0:.1f} s)',
              flush=True)
        return {**counts, 'samples': int(len(obs)), 'mse': mse,
                'wall_s': round(time.time() - t0, 2)}

    def _command(self, argv: list[str] | None) -> str:
        argv_used = sys.argv[1:] if argv is None else argv
        command = 'origami-train ' + ' '.join(shlex.quote(a) for a in argv_used)
        if self.resumed and (self.out / 'command.txt').is_file():
            # keep the history: the commands that made the checkpoint, oldest first
            command = (self.out / 'command.txt').read_text().rstrip('\n') + '\n' + command
        return command

    # the policy and its evaluation -------------------------------------------------------
    def final_design(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(design, mean, std)`` of the run now (the library's: the one for the task goal)."""
        if self.goal_lib is not None:   # per-goal designs; the one planned for the task's own goal
            S = self.goal_lib['default_design']
            return S, S, np.zeros_like(S)
        if self.dist is None:
            return self.fixed, self.fixed, np.zeros_like(self.fixed)
        d = self.dist
        return d.mode(), d.to_stiffness(d.mean_np), d.std

    def act(self, o: np.ndarray) -> np.ndarray:
        """The deterministic policy on raw observations."""
        return self.model.predict(self.vec.normalize_obs(o), deterministic=True)[0]

    def evaluate_now(self) -> dict:
        """A deterministic evaluation (exact final design, and randomised arms)."""
        ev_cfg, spec, rnd = self.cfg.get('evaluation') or {}, self.venv.spec_task, self.rnd
        seed = int(ev_cfg.get('seed', 1000))
        if self.goal_lib is not None:   # any goal: 64 library entries, exact and randomised arms
            from origami_ros.design.rollout import evaluate_library  # noqa: PLC0415
            ex = evaluate_library(self.act, self.goal_lib['library'], spec, 64, seed)
            row = _eval_row(ex)
            if rnd is not None:
                r = evaluate_library(self.act, self.goal_lib['library'], spec, 64, seed,
                                     randomisation=rnd)
                row.update(_randomised_row(r))
            return row
        S = self.final_design()[0]
        row = _eval_row(evaluate_batch(self.act, spec, S, 1))
        k = int(ev_cfg.get('randomised_episodes', 0))
        if rnd is not None and k > 0:
            row.update(_randomised_row(evaluate_batch(self.act, spec, S, k, randomisation=rnd,
                                                      seed=seed)))
        return row

    # the checkpoint ---------------------------------------------------------------------
    def design_json(self, steps: int) -> dict:
        """The checkpoint's ``design.json`` at ``steps``."""
        S, mean, std = self.final_design()
        a = self.args
        return {'stiffness': [float(x) for x in S], 'mean': [float(x) for x in mean],
                'std': [float(x) for x in std],
                'std_normalised': True if self.dist is not None else None,
                'task': a.task, 'n_modules': a.n_modules,
                'obs_size': observation_size(a.n_modules),
                'design_spec': a.design, 'timesteps': int(steps),
                **(self.goal_lib['design_info'] if self.goal_lib is not None else {})}

    def snapshot(self, steps: int) -> None:
        """``history/step_<steps>/``: the policy, its normalisation and design (atomic)."""
        d = self.out / 'history' / f'step_{steps:09d}'
        tmp = d.with_name(d.name + '.tmp')
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        self.model.save(str(tmp / 'policy.zip'))
        self.vec.save(str(tmp / 'vecnormalize.pkl'))
        write_json(tmp / 'design.json', self.design_json(steps))
        shutil.rmtree(d, ignore_errors=True)
        tmp.rename(d)

    def save(self) -> None:
        """Write the checkpoint directory atomically (``coopt.checkpoint.write_atomic``)."""
        t0 = time.time()
        write_atomic(self.out, self._write_checkpoint)
        print(f'checkpoint {self.out} at {self.model.num_timesteps} steps '
              f'({time.time() - t0:.1f}s)', flush=True)

    def _write_checkpoint(self, d: Path) -> None:
        m, a = self.model, self.args
        m.save(str(d / 'policy.zip'))
        self.vec.save(str(d / 'vecnormalize.pkl'))
        # the deployed policy without torch (policy_node; docs/deployment.md)
        export_policy(m, self.vec, d / EXPORT_NAME, source_hash(d))
        write_json(d / 'design.json', self.design_json(m.num_timesteps))
        if self.goal_lib is not None:
            shutil.copyfile(a.goal_library, d / 'goal_library.npz')
        run_config = {'task': a.task, 'design': a.design, 'n_modules': a.n_modules,
                      'seed': a.seed, 'timesteps': a.timesteps, 'history': self.history,
                      'training': self.cfg,
                      'model': {k: v for k, v in vars(self.venv.core.model.params).items()
                                if k != 'solver'}}
        (d / 'config.yaml').write_text(yaml.safe_dump(run_config, sort_keys=False))
        (d / 'command.txt').write_text(self.command + '\n')
        with open(d / 'curve.csv', 'w', newline='') as f:
            w = csv.writer(f)
            w.writerow(CURVE_HEADER)
            w.writerows(self.log.rows)
        _write_rows_csv(d / 'evals.csv', self.evals)
        plot_curve(self.log.rows, d / 'curve.png', f'{a.task} / {a.design}', self.evals)
        if self.dist is not None:
            torch.save(self.dist.state_dict(), d / 'coopt_state.pt')
        if self.warm_report is not None:
            write_json(d / 'warm_start.json', self.warm_report)
        write_json(d / 'manifest.json', {'timesteps': int(m.num_timesteps),
                                         'files': sorted(x.name for x in d.iterdir())})

    # learning ---------------------------------------------------------------------------
    def callbacks(self) -> CallbackList:
        """The run's callbacks: curve, schedules, co-optimisation, anchor, evaluation, saving."""
        a, ppo_cfg, cfg = self.args, self.ppo_cfg, self.cfg
        ent = ppo_cfg['ent_coef']
        ent = ent if isinstance(ent, (list, tuple)) else [ent, ent]
        out = [self.log, EntropySchedule(float(ent[0]), float(ent[1]), a.timesteps)]
        bounds = self.pol_cfg.get('log_std_bounds')
        if bounds:
            out.append(LogStdBound(float(bounds[0]), float(bounds[1])))
        if self.dist is not None:
            out.append(CoOptCallback(self.dist, self.log))
        anchor = (self.method_cfg.get('demo_start') or {}).get('anchor')
        if anchor and self.demo_data is not None:
            out.append(DemoAnchor(self.vec, *self.demo_data, lr=float(anchor['lr']),
                                  decay_steps=int(float(anchor['decay']) * a.timesteps),
                                  epochs=int(anchor.get('epochs', 1)), seed=a.seed))
        ev_cfg = cfg.get('evaluation') or {}
        if ev_cfg.get('every'):
            out.append(EvalHistory(int(ev_cfg['every']), self.evaluate_now, self.evals,
                                   int(ev_cfg.get('snapshot_every', 0)), self.snapshot))
        out.append(PeriodicCheckpoint(cfg['checkpoint_every'], self.save))
        return CallbackList(out)

    def learn(self) -> dict:
        """Train to the budget, evaluate, save; the final summary line's fields."""
        m = self.model
        remaining = self.args.timesteps - m.num_timesteps
        if remaining > 0:
            m.learn(total_timesteps=remaining, callback=self.callbacks(),
                    reset_num_timesteps=not self.resumed,
                    progress_bar=not self.args.no_progress, tb_log_name='ppo')
        if not self.evals or self.evals[-1]['timesteps'] != m.num_timesteps:
            self.evals.append({'timesteps': int(m.num_timesteps), **self.evaluate_now()})
        self.save()
        S = self.final_design()[0]
        return {'out': str(self.out), 'timesteps': int(m.num_timesteps),
                'final_stiffness': [round(float(x), 4) for x in S],
                'final_eval': self.evals[-1],
                'last_curve_row': list(self.log.rows[-1]) if self.log.rows else None}


def _eval_row(ex: dict) -> dict:
    return {'success': float(np.mean(ex['success'])),
            'final_distance_mm': float(np.median(ex['final_distance_mm'])),
            'collided': float(np.mean(ex['collided']))}


def _randomised_row(r: dict) -> dict:
    return {'dr_success': float(r['success'].mean()), 'dr_collision': float(r['collided'].mean()),
            'dr_median_distance_mm': float(np.median(r['final_distance_mm']))}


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


def plot_curve(rows: list, path: Path, title: str, evals: list[dict] | None = None) -> None:
    """Training curve (PNG): mean return, and the success of both kinds, clearly labelled.

    Args:
        rows: curve rows (timesteps, mean return, stochastic training success, distance, episodes).
        path: output file.
        title: figure title.
        evals: deterministic evaluation rows (``timesteps``, ``success``, ``dr_success``...).
    """
    # lazy: plotting only at checkpoints. A Figure on its own Agg canvas rather than pyplot's:
    # the same PNG, byte for byte (test/unit/test_curve_plot.py), without importing pyplot
    # (~0.15-0.2 of the ~0.8 CPU s the first plot of a run costs) or using its figure registry
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
    from matplotlib.figure import Figure  # noqa: PLC0415
    fig = Figure(figsize=(10, 3.5))
    FigureCanvasAgg(fig)
    ax, ax2 = fig.subplots(1, 2)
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
