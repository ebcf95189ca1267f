"""``origami-eval DIR [--episodes K] [--mcap FILE] [--plot FILE] [--no-guard]``: evaluate one.

``origami-eval --scenes N --seed K [--task T] [--out FILE]``: held-out generated scenes (family
``K``, ``docs/scenes.md``), one goal each; ``origami-eval --scene FILE [--goals G] [--seed K]``:
one scene file with ``G`` goals of the task's region. Both plan every goal in its scene (the
planner beside a cross-entropy search) and drive the feasible ones with the model-based guarded
closed loop, the task's any-goal policy + guard and the plan open loop
(:mod:`origami_ros.design.scene_eval`; ``DIR``, if given, is the any-goal checkpoint); JSON to
``--out`` (default ``out/scenes.json``), saved after every goal: a run whose ``--out`` holds
goals of the same settings continues after them (``--restart``: start over).

``origami-eval --robustness DIR [DIR ...] --out OUT [--episodes K] [--seed S] [--goals G]
[--arm-draws A] [--explain-misses LEVEL]``: success, final
distance and collisions of each checkpoint over seeded model-error levels (exact; ±0.02-0.20
absolute and ±5/10/20 % stiffness error; ±10 % force limit;
:mod:`origami_ros.evaluation.robustness`),
written as ``OUT/robustness.md``, ``.json`` and ``.png`` (success against error); every
checkpoint twice on the same arms, the policy alone and ``+ guard`` (the command guard of
:mod:`origami_ros.guard`, as deployed); any-goal checkpoints on ``--goals`` planned
held-out goals, each meeting ``--arm-draws`` drawn arms per perturbed level, their success also
split by the planner's rating of each goal (``ReachPlan.rated_robust``); ``--explain-misses``
sorts every miss of the guarded run at that level by what any command does on its true arm
(:func:`origami_ros.evaluation.robustness.explain_misses`).

Runs the deterministic policy on the checkpoint's final design, every command through the
command guard as ``policy_node`` does (:mod:`origami_ros.guard`; ``--no-guard``: the
policy alone). The environment is deterministic, so every episode is the same one;
``--episodes`` repeats it and reports the spread, which must be zero. Prints a JSON summary
(success, final and minimum distance, collisions, steps, stiffness, guard settings),
optionally records the episode to MCAP (ROS 2 profile, the same topics and types the ROS
nodes publish) and draws the tip trajectory with the final arm shape, goal and obstacles in
3-D.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from origami_ros.coopt.checkpoint import load_policy
from origami_ros.envs.tasks import load_task
from origami_ros.evaluation.robustness import (
    LEVELS,
    held_out_plans,
    largest_tolerated_abs_error,
    robustness_with_guard,
    write_report,
)
from origami_ros.evaluation.rollout import Episode, plot_episode, run_episode
from origami_ros.guard.command_guard import guard_for_task
from origami_ros.guard.settings import load_guard_settings


def record_episode_mcap(ep: Episode, path: str | Path, n_modules: int,
                        period_s: float = 0.1) -> None:
    """Write an offline episode to MCAP (tip, commands, collisions, 3-D scene /viz/scene)."""
    from origami_ros.evaluation.offline_recording import write_offline_episode  # noqa: PLC0415 - lazy: mcap only here
    write_offline_episode(ep, path, n_modules=n_modules, period_s=period_s)


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``origami-eval`` (module docstring)."""
    ap = argparse.ArgumentParser(prog='origami-eval', description=__doc__.split('\n')[0])
    ap.add_argument('checkpoint', nargs='*',
                    help='checkpoint directory (policy.zip, vecnormalize.pkl, design.json, ...); '
                         'several with --robustness')
    ap.add_argument('--episodes', type=int, default=None,
                    help='episodes (default 1; --robustness: per perturbed level, default 32)')
    ap.add_argument('--mcap', default=None, help='record the episode to this MCAP file')
    ap.add_argument('--plot', default=None, help='write a 3-D plot (PNG) of the episode')
    ap.add_argument('--robustness', action='store_true', help='evaluate over model-error levels')
    ap.add_argument('--seed', type=int, default=0, help='--robustness: seed of the drawn arms')
    ap.add_argument('--out', default='out/robustness', help='--robustness: output folder')
    ap.add_argument('--no-guard', action='store_true',
                    help='the policy alone, without the command guard (shield and corrector of '
                         'config/safety_shield.yaml, on by default as in policy_node)')
    ap.add_argument('--arm-draws', type=int, default=1,
                    help='--robustness, any-goal checkpoints: arms each goal meets per '
                         'perturbed level (draw k seeded seed + level + 100 k; default 1)')
    ap.add_argument('--goals', type=int, default=32,
                    help='--robustness, any-goal checkpoints: held-out goals planned (seed 2); '
                         'the planner-feasible ones are the episodes of every level')
    ap.add_argument('--explain-misses', action='append', default=[], metavar='LEVEL',
                    choices=[lv[0] for lv in LEVELS],
                    help='--robustness, any-goal checkpoints with the guard: for every miss at '
                         'this level (repeatable, e.g. "±0.05 abs"), what any command does on '
                         'the true arm: out of reach / only near a wall / controller')
    ap.add_argument('--arm-config', default='',
                    help='arm file of the arm that runs (docs/calibration.md); also the '
                         'controller\'s model unless --controller-arm-config')
    ap.add_argument('--controller-arm-config', default='',
                    help='arm file the guard and the policy\'s design use as their model')
    ap.add_argument('--scene', default=None, help='evaluate this scene file (module docstring)')
    ap.add_argument('--scenes', type=int, default=None,
                    help='evaluate N held-out generated scenes of family --seed')
    ap.add_argument('--task', default='reach',
                    help='--scene/--scenes: episode settings, goal region and policy')
    ap.add_argument('--restart', action='store_true',
                    help='--scene/--scenes: start over instead of continuing the goals in --out')
    return ap


def _one_checkpoint(args: argparse.Namespace) -> int:
    """Episodes of one checkpoint (``args.checkpoint``, ``args.episodes``): its summary."""
    try:
        policy = load_policy(args.checkpoint)
    except (FileNotFoundError, ValueError) as e:
        print(f'origami-eval: {e}', file=sys.stderr)
        return 2
    from origami_ros.calibration.cli_arms import resolve_arms  # noqa: PLC0415
    try:
        arms = resolve_arms(args.arm_config, args.controller_arm_config)
    except (OSError, ValueError) as e:
        print(f'origami-eval: {e}', file=sys.stderr)
        return 2
    guard = None
    spec = load_task(policy.task, n_modules=policy.n_modules)
    if not args.no_guard:
        guard = guard_for_task(spec, *load_guard_settings(),
                               model=arms.model if arms else None)
    if arms is not None:
        from origami_ros.evaluation.rollout import evaluate_batch  # noqa: PLC0415
        r = evaluate_batch(policy.act, spec, policy.stiffness, 1, guard=guard,
                           true_arms=arms.arrays(policy.stiffness[None]), model=arms.model)
        print(json.dumps({'checkpoint': str(args.checkpoint), 'task': policy.task,
                          'arm': arms.true.name, 'controller_arm': arms.controller.name,
                          'success': bool(r['success'][0]),
                          'final_distance_mm': float(r['final_distance_mm'][0]),
                          'collided': bool(r['collided'][0]), 'steps': int(r['steps'][0]),
                          'guard': guard.settings() if guard is not None else None}, indent=2))
        return 0
    eps = [run_episode(policy, guard=guard) for _ in range(args.episodes)]
    s = eps[0].summary()
    s['guard'] = guard.settings() if guard is not None else None
    finals = np.array([e.distances[-1] for e in eps])
    s.update({'checkpoint': str(args.checkpoint), 'task': policy.task, 'episodes': args.episodes,
              'success_rate': float(np.mean([e.summary()['success'] for e in eps])),
              'final_distance_spread_mm': float(finals.max() - finals.min())})
    if args.plot:
        plot_episode(eps[0], args.plot,
                     title=f"{policy.task}: final distance {s['final_distance_mm']:.2f} mm")
        s['plot'] = args.plot
    if args.mcap:
        record_episode_mcap(eps[0], args.mcap, policy.n_modules)
        s['mcap'] = args.mcap
    print(json.dumps(s, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``origami-eval``: 0 on success, 2 for an unusable checkpoint."""
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.scene is not None or args.scenes is not None:
        return _scenes(ap, args)
    if not args.checkpoint:
        ap.error('give a checkpoint directory (or --scene FILE / --scenes N)')
    if args.episodes is not None and args.episodes < 1:
        ap.error('--episodes must be >= 1')
    if args.arm_draws < 1:
        ap.error('--arm-draws must be >= 1')
    if args.robustness and (args.arm_config or args.controller_arm_config):
        ap.error('--arm-config is not used by --robustness (its levels draw the arms); see '
                 'tools/calibration_eval.py')
    if args.robustness:
        return _robustness(args)
    if len(args.checkpoint) != 1:
        ap.error('give one checkpoint (several only with --robustness)')
    args.checkpoint = args.checkpoint[0]
    args.episodes = args.episodes or 1
    return _one_checkpoint(args)


def _scenes(ap: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from origami_ros.design import scene_eval  # noqa: PLC0415 - lazy: only this mode

    if args.scene is not None and args.scenes is not None:
        ap.error('give --scene FILE or --scenes N, not both')
    if args.scenes is not None and args.scenes < 1:
        ap.error('--scenes must be >= 1')
    if len(args.checkpoint) > 1:
        ap.error('--scene/--scenes take at most one (any-goal) checkpoint')
    out = 'out/scenes.json' if args.out == 'out/robustness' else args.out
    argv = (['--scenes', str(args.scenes)] if args.scenes is not None
            else ['--scene', args.scene, '--goals', str(args.goals)])
    argv += ['--seed', str(args.seed), '--task', args.task, '--out', out]
    if args.checkpoint:
        argv += ['--checkpoint', args.checkpoint[0]]
    if args.restart:
        argv.append('--restart')
    if args.scene is not None:
        from origami_ros.envs.scene import SceneError, load_scene  # noqa: PLC0415
        try:
            load_scene(args.scene)
        except SceneError as e:
            print(f'origami-eval: {e}', file=sys.stderr)
            return 2
    return scene_eval.main(argv)


def _robustness(args: argparse.Namespace) -> int:
    results = {}
    for c in args.checkpoint:
        try:
            policy = load_policy(c)
        except (FileNotFoundError, ValueError) as e:
            print(f'origami-eval: {e}', file=sys.stderr)
            return 2
        plans = held_out_plans(policy.task, args.goals, n_modules=policy.n_modules,
                               progress=True) \
            if policy.design.get('any_goal') else None
        rows = robustness_with_guard(policy, args.episodes or 32, args.seed, plans=plans,
                                     arm_draws=args.arm_draws,
                                     explain=tuple(args.explain_misses) if plans else (),
                                     progress=True)
        results[str(c)] = rows['policy']
        results[f'{c} + guard'] = rows['policy + guard']
    write_report(results, Path(args.out))
    print((Path(args.out) / 'robustness.md').read_text())
    for name, rows in results.items():
        print(f'{name}: success >= 95 % up to an absolute stiffness error of '
              f'±{largest_tolerated_abs_error(rows):.2f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
