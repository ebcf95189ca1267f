"""``origami-reach``: plan a design for a goal chosen now, then drive there with the policy.

    origami-reach --task one_obstacle --goal=-55,5,45 [--checkpoint DIR] [--json]
        [--mcap FILE] [--plot FILE] [--no-guard]

The goal is in mm in the world frame (``base_link``; write ``--goal=-55,5,45`` when it starts
with a minus sign). Steps: :func:`origami_ros.design.plan_reach` finds a stiffness and a
collision-free tendon path for the goal on the model; the any-goal policy of the task
(``checkpoints/<task>/any_goal`` unless ``--checkpoint``) then drives the model arm with that
design to the goal in closed loop (the training environment's episode: straight arm at D = 0,
at most 5 mm per tendon a step, 100 steps, a collision ends it), every command through the
command guard as ``policy_node`` does (:mod:`origami_ros.guard`: shield and terminal
corrector; ``--no-guard``: the policy alone).

Prints one JSON line (``--json``; otherwise the same object indented): ``goal_mm``,
``feasible``, ``stiffness``, ``tendon_commands_mm`` (every command the policy sent, in order),
``final_tip_mm``, ``final_distance_mm``, ``collided``, ``success``, ``plan_s``, ``steps``,
plus ``closest_tip_mm`` (infeasible goals), ``plan_final_distance_mm``, ``checkpoint`` and
``guard`` (its settings, null without).

Exit status: 0 the goal was reached (within 3 mm, no collision); 1 it was not, or the planner
found it infeasible (then nothing is driven, and the closest reachable point is reported);
2 bad input (the goal is not three finite numbers, lies outside the workspace, or the task or
checkpoint is unknown / unusable), with a message on stderr saying what was wrong.

Workspace: the tip can never be farther from the base's centre (0, 0, 0) than the straight
arm's tip (37.5 N + 1.5 mm, spec) plus a 5 % margin (the rigid links are slightly longer than
the module height), nor below the base plate (z < 0); goals outside that are bad input, goals
inside it that no design reaches are infeasible.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from origami_ros.coopt.checkpoint import load_policy
from origami_ros.design import plan_reach
from origami_ros.design.rollout import run_policy
from origami_ros.design.tendon_paths import simulate_paths
from origami_ros.envs.tasks import load_task, task_names
from origami_ros.evaluation.offline_recording import write_offline_episode
from origami_ros.evaluation.rollout import Episode, plot_episode
from origami_ros.guard.command_guard import guard_for_task
from origami_ros.guard.settings import load_guard_settings
from origami_ros.locate import default_checkpoint
from origami_ros.model import ForwardModel

USAGE = 'three comma-separated numbers x,y,z in mm'


def parse_goal(text: str) -> np.ndarray:
    """``'x,y,z'`` (mm) -> (3,) array; ``ValueError`` naming the problem."""
    parts = [s.strip() for s in str(text).split(',')]
    if len(parts) != 3:
        raise ValueError(f'--goal must be {USAGE}, got {text!r}')
    try:
        g = np.array([float(s) for s in parts])
    except ValueError:
        raise ValueError(f'--goal must be {USAGE}, got {text!r}') from None
    if not np.all(np.isfinite(g)):
        raise ValueError(f'--goal must be finite numbers, got {text!r}')
    return g


def check_workspace(goal: np.ndarray, n_modules: int) -> None:
    """``ValueError`` when ``goal`` (mm) lies where no tip can ever be (module docstring)."""
    reach = 1.05 * (37.5 * n_modules + 1.5)
    r = float(np.linalg.norm(goal))
    if r > reach or goal[2] < 0.0:
        raise ValueError(f'--goal {goal.tolist()} mm is outside the workspace: the tip stays '
                         f'within {reach:.1f} mm of the base centre and above z = 0 '
                         f'(this goal is {r:.1f} mm away, z = {goal[2]:g})')


def main(argv=None) -> int:
    """Command line (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(prog='origami-reach', description=__doc__.split('\n')[0])
    ap.add_argument('--task', required=True, help='reach | one_obstacle | two_obstacles')
    ap.add_argument('--goal', required=True, help='x,y,z in mm (e.g. --goal=-55,5,45)')
    ap.add_argument('--checkpoint', default=None, help='any-goal checkpoint directory '
                    '(default: the shipped checkpoints/<task>/any_goal)')
    ap.add_argument('--json', action='store_true', help='one JSON line (default: indented)')
    ap.add_argument('--mcap', default=None, help='record the episode to this MCAP file')
    ap.add_argument('--plot', default=None, help='write a 3-D plot (PNG) of the episode')
    ap.add_argument('--time-limit', type=float, default=10.0, help='planner time limit, s')
    ap.add_argument('--seed', type=int, default=0, help='planner seed')
    ap.add_argument('--no-guard', action='store_true',
                    help='the policy alone, without the command guard (config/safety_shield.yaml)')
    args = ap.parse_args(argv)

    def bad(msg: str) -> int:
        print(f'origami-reach: {msg}', file=sys.stderr)
        return 2

    if args.task not in task_names():
        return bad(f'unknown task {args.task!r}; choose one of {task_names()}')
    try:
        goal = parse_goal(args.goal)
        spec = load_task(args.task)
        check_workspace(goal, spec.n_modules)
    except ValueError as e:
        return bad(str(e))
    if not (np.isfinite(args.time_limit) and args.time_limit > 0):
        return bad(f'--time-limit must be a positive number of seconds, got {args.time_limit}')

    ck = args.checkpoint or default_checkpoint(args.task, 'any_goal')
    if ck is None:
        return bad(f'no any-goal checkpoint for task {args.task!r} found; pass --checkpoint DIR')
    try:
        policy = load_policy(ck, n_modules=spec.n_modules)
    except (FileNotFoundError, ValueError) as e:
        return bad(str(e))
    if not policy.design.get('any_goal'):
        return bad(f'checkpoint {ck} is not an any-goal checkpoint (design.json has no any_goal)')
    if policy.task != args.task:
        return bad(f'checkpoint {ck} was trained for task {policy.task!r}, not {args.task!r}')

    plan = plan_reach(goal, spec, seed=args.seed, time_limit_s=args.time_limit)
    out = {'goal_mm': goal.tolist(), 'task': args.task, 'feasible': bool(plan.feasible),
           'stiffness': [round(float(s), 6) for s in plan.stiffness],
           'plan_s': round(plan.solve_s, 4),
           'plan_final_distance_mm': round(plan.final_distance_mm, 4), 'checkpoint': str(ck)}
    if not plan.feasible:
        out.update({'tendon_commands_mm': [], 'final_tip_mm': None, 'final_distance_mm': None,
                    'collided': False, 'success': False, 'steps': 0,
                    'closest_tip_mm': [round(float(x), 4) for x in plan.closest_tip],
                    'message': f'no design found that reaches the goal; the closest reachable '
                               f'point found is {np.round(plan.closest_tip, 2).tolist()} mm '
                               f'({plan.final_distance_mm:.2f} mm away)'})
        print(json.dumps(out) if args.json else json.dumps(out, indent=2))
        return 1
    guard = None if args.no_guard else guard_for_task(spec, *load_guard_settings())
    out['guard'] = guard.settings() if guard is not None else None
    r = run_policy(policy, [plan], spec, guard=guard)
    steps = int(r['steps'][0])
    cmds = r['commands'][0, 1:steps + 1]
    out.update({'tendon_commands_mm': np.round(cmds, 4).tolist(),
                'final_tip_mm': np.round(r['final_tip'][0], 4).tolist(),
                'final_distance_mm': round(float(r['final_distance_mm'][0]), 4),
                'collided': bool(r['collided'][0]), 'success': bool(r['success'][0]),
                'steps': steps})
    if args.plot or args.mcap:
        ep = _episode(r, plan, spec, steps)
        if args.plot:
            plot_episode(ep, args.plot,
                         title=f'{args.task}: goal {np.round(goal, 1).tolist()} mm, '
                               f'final distance {out["final_distance_mm"]:.2f} mm')
            out['plot'] = args.plot
        if args.mcap:
            write_offline_episode(ep, args.mcap, n_modules=spec.n_modules)
            out['mcap'] = args.mcap
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0 if out['success'] else 1


def _episode(r: dict, plan, spec, steps: int):
    """The closed-loop run as an :class:`origami_ros.evaluation.rollout.Episode` (plot, MCAP)."""
    cmds = r['commands'][0, :steps + 1]
    fm = ForwardModel(spec.n_modules)
    eq, _, _ = simulate_paths(fm, plan.stiffness[None], cmds[None], ())
    tips = r['tips'][0, :steps + 1]
    dist = np.linalg.norm(tips - plan.goal_mm, axis=1)
    coll = np.zeros(steps + 1, dtype=bool)
    coll[-1] = bool(r['collided'][0])
    return Episode(tips=tips, commands=cmds, distances=dist, collisions=coll,
                   final_plate_poses=eq.plate_poses[0].copy(), stiffness=plan.stiffness.copy(),
                   goal=plan.goal_mm.copy(), obstacles=spec.obstacles,
                   converged=np.ones(steps + 1, bool))


if __name__ == '__main__':
    sys.exit(main())
