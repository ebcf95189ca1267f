"""``origami-reach``: plan a design for a goal chosen now, then drive there with the policy.

    origami-reach --task one_obstacle --goal -55,5,45 [--checkpoint DIR] [--json]
        [--mcap FILE] [--plot FILE] [--no-guard] [--full-episode] [--scene FILE]

``--scene FILE`` (a scene file, ``docs/scenes.md``): its boxes replace the task's obstacles for
the planner, the guard and the collision check (the task still gives the episode settings and
the policy); the planner then takes its warm starts from every task's library
(:func:`origami_ros.design.scene_plan.plan_in_scene`). A scene in which the straight arm
already collides is bad input. The JSON line gains ``scene`` (the file) and ``n_boxes``.

The goal is in mm in the world frame (``base_link``), typed as ``--goal -55,5,45``,
``--goal -55 5 45`` or ``--goal=-55,5,45`` (:mod:`origami_ros.cli.points`). Steps:
:func:`origami_ros.design.plan_reach` finds a stiffness and a collision-free tendon path for the
goal on the model; the any-goal policy of the task (``checkpoints/<task>/any_goal`` unless
``--checkpoint``) then drives the model arm with that design to the goal in closed loop (the
training environment's dynamics: straight arm at D = 0, at most 5 mm per tendon a step, at most
100 steps, a collision ends it), every command through the command guard as ``policy_node``
does (:mod:`origami_ros.guard`: shield and terminal corrector; ``--no-guard``: the
policy alone). The episode ends on arrival: once the tip was within ``success_mm`` (3 mm) for
3 consecutive steps (:mod:`origami_ros.envs.arrival`; ``--full-episode``: all 100 steps).

The goal rule (``docs/goals.md``, :mod:`origami_ros.design.goal_rules`, the same in
``origami-bringup --goals`` and ``policy_node``'s ``/goal_pose``): a goal outside the task's
goal region but inside the workspace gets a warning on stderr at once and is planned and
driven all the same (``in_goal_region: false`` and ``warning`` in the JSON); a goal outside the
workspace is refused at once (exit 2) with the closest reachable point known.

Prints one JSON line (``--json``; otherwise the same object indented): ``goal_mm``,
``feasible``, ``in_goal_region``, ``stiffness``, ``tendon_commands_mm`` (every command the
policy sent, in order, one per step), ``final_tip_mm``, ``final_distance_mm``, ``collided``,
``success``, ``plan_s``, ``steps``, ``done_reason`` (``arrived``, ``max_steps``, ``collision``,
``refused``), plus ``closest_tip_mm`` (infeasible goals), ``plan_final_distance_mm``,
``checkpoint`` and ``guard`` (its settings, null without).

Exit status: 0 the goal was reached (within 3 mm, no collision); 1 it was not, or the planner
found it infeasible (then nothing is driven, and the closest reachable point is reported);
2 bad input (the goal is not three finite numbers, lies outside the workspace, or the task or
checkpoint is unknown / unusable), with a message on stderr saying what was wrong.

Workspace: the tip can never be farther from the base's centre (0, 0, 0) than the straight
arm's tip (37.5 N + 1.5 mm, spec) plus a 5 % margin (the rigid links are slightly longer than
the module height), nor below the base plate (z < 0).
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from origami_ros.cli.points import PointParser, parse_point
from origami_ros.design.goal_rules import workspace_radius_mm
from origami_ros.envs.arrival import ARRIVAL_HOLD_STEPS

USAGE = 'three comma-separated numbers x,y,z in mm'


def parse_goal(text: str) -> np.ndarray:
    """``'x,y,z'`` (mm) -> (3,) array; ``ValueError`` naming the problem."""
    return parse_point(text, '--goal')


def check_workspace(goal: np.ndarray, n_modules: int) -> None:
    """``ValueError`` when ``goal`` (mm) lies where no tip can ever be (module docstring)."""
    reach = workspace_radius_mm(n_modules)
    r = float(np.linalg.norm(goal))
    if r > reach or goal[2] < 0.0:
        raise ValueError(f'--goal {goal.tolist()} mm is outside the workspace: the tip stays '
                         f'within {reach:.1f} mm of the base centre and above z = 0 '
                         f'(this goal is {r:.1f} mm away, z = {goal[2]:g})')


def build_parser() -> PointParser:
    """The command line (module docstring)."""
    ap = PointParser(prog='origami-reach', description=__doc__.split('\n')[0])
    ap.add_argument('--task', required=True, help='reach | one_obstacle | two_obstacles')
    ap.add_point('--goal', required=True)
    ap.add_argument('--checkpoint', default=None, help='any-goal checkpoint directory '
                    '(default: the shipped checkpoints/<task>/any_goal)')
    ap.add_argument('--json', action='store_true', help='one JSON line (default: indented)')
    ap.add_argument('--mcap', default=None, help='record the episode to this MCAP file')
    ap.add_argument('--plot', default=None, help='write a 3-D plot (PNG) of the episode')
    ap.add_argument('--time-limit', type=float, default=10.0, help='planner time limit, s')
    ap.add_argument('--seed', type=int, default=0, help='planner seed')
    ap.add_argument('--scene', default=None,
                    help="a scene file (docs/scenes.md): its boxes replace the task's obstacles")
    ap.add_argument('--no-guard', action='store_true',
                    help='the policy alone, without the command guard (config/safety_shield.yaml)')
    ap.add_argument('--full-episode', action='store_true',
                    help=f'run all max_steps steps instead of ending on arrival (tip within '
                         f'success_mm for {ARRIVAL_HOLD_STEPS} consecutive steps)')
    ap.add_argument('--arm-config', default='',
                    help='arm file of the arm that runs (docs/calibration.md); also the '
                         'controller\'s model unless --controller-arm-config (default nominal)')
    ap.add_argument('--controller-arm-config', default='',
                    help='arm file the planner, guard and policy use as their model')
    return ap


class _Refused(Exception):
    """A refused command line: the message (exit status 2)."""


def _scene_spec(args: argparse.Namespace, spec: object) -> tuple[object, object]:
    """``(scene, the task with its boxes)`` for ``--scene`` (``(None, spec)`` without)."""
    if args.scene is None:
        return None, spec
    from origami_ros.design.scene_plan import spec_with_scene  # noqa: PLC0415 - lazy
    from origami_ros.envs.scene import SceneError, load_scene, start_collision  # noqa: PLC0415
    from origami_ros.model import ForwardModel  # noqa: PLC0415
    try:
        scene = load_scene(args.scene)
    except SceneError as e:
        raise _Refused(str(e)) from None
    fm0 = ForwardModel(spec.n_modules)
    start = fm0.solve(np.zeros(3), np.ones(fm0.n_stiffness))
    why = start_collision(scene, start.plate_poses, fm0.params.clearance)
    if why:
        raise _Refused(f'scene {args.scene} refused: {why}')
    return scene, spec_with_scene(spec, scene)


def _any_goal_policy(args: argparse.Namespace, spec: object) -> tuple[object, object]:
    """``(checkpoint, policy)``: ``--checkpoint`` or the task's shipped any-goal checkpoint."""
    from origami_ros.coopt.checkpoint import load_policy  # noqa: PLC0415
    from origami_ros.locate import default_checkpoint  # noqa: PLC0415
    ck = args.checkpoint or default_checkpoint(args.task, 'any_goal')
    if ck is None:
        raise _Refused(f'no any-goal checkpoint for task {args.task!r} found; pass '
                       f'--checkpoint DIR')
    try:
        policy = load_policy(ck, n_modules=spec.n_modules)
    except (FileNotFoundError, ValueError) as e:
        raise _Refused(str(e)) from None
    if not policy.design.get('any_goal'):
        raise _Refused(f'checkpoint {ck} is not an any-goal checkpoint (design.json has no '
                       f'any_goal)')
    if policy.task != args.task:
        raise _Refused(f'checkpoint {ck} was trained for task {policy.task!r}, not '
                       f'{args.task!r}')
    return ck, policy


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring); returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        return _reach(args)
    except _Refused as e:
        print(f'origami-reach: {e}', file=sys.stderr)
        return 2


def _reach(args: argparse.Namespace) -> int:
    if not (np.isfinite(args.time_limit) and args.time_limit > 0):
        raise _Refused(f'--time-limit must be a positive number of seconds, got '
                       f'{args.time_limit}')
    from origami_ros.calibration.cli_arms import resolve_arms  # noqa: PLC0415
    try:
        arms = resolve_arms(args.arm_config, args.controller_arm_config)
    except (OSError, ValueError) as e:
        raise _Refused(str(e)) from None
    # lazy: the task tables, the planner and torch only after the command line was accepted
    from origami_ros.design.goal_rules import check_run_time_goal  # noqa: PLC0415
    from origami_ros.envs.tasks import load_task, task_names  # noqa: PLC0415
    if args.task not in task_names():
        raise _Refused(f'unknown task {args.task!r}; choose one of {task_names()}')
    goal = args.goal
    spec = load_task(args.task)
    verdict = check_run_time_goal(goal, spec)
    if verdict.refused:                 # outside the workspace: at once, nothing planned
        raise _Refused(verdict.message)
    if verdict.message:
        print(f'origami-reach: warning: {verdict.message}', file=sys.stderr, flush=True)
    scene, spec = _scene_spec(args, spec)
    ck, policy = _any_goal_policy(args, spec)

    from origami_ros.design import plan_reach  # noqa: PLC0415
    model = arms.model if arms else None
    if scene is None:
        plan = plan_reach(goal, spec, seed=args.seed, time_limit_s=args.time_limit, model=model)
    else:
        from origami_ros.design.scene_plan import plan_in_scene  # noqa: PLC0415 - lazy
        plan = plan_in_scene(goal, spec, seed=args.seed, time_limit_s=args.time_limit,
                             model=model)
    out = {'goal_mm': goal.tolist(), 'task': args.task, 'feasible': bool(plan.feasible),
           **verdict.fields(),
           'stiffness': [round(float(s), 6) for s in plan.stiffness],
           'plan_s': round(plan.solve_s, 4),
           'plan_final_distance_mm': round(plan.final_distance_mm, 4), 'checkpoint': str(ck)}
    if scene is not None:
        out.update({'scene': str(args.scene), 'n_boxes': len(scene)})
    if not plan.feasible:
        out.update({'tendon_commands_mm': [], 'final_tip_mm': None, 'final_distance_mm': None,
                    'collided': False, 'success': False, 'steps': 0, 'done_reason': 'refused',
                    'closest_tip_mm': [round(float(x), 4) for x in plan.closest_tip],
                    'message': f'no design found that reaches the goal; the closest reachable '
                               f'point found is {np.round(plan.closest_tip, 2).tolist()} mm '
                               f'({plan.final_distance_mm:.2f} mm away)'})
        print(json.dumps(out) if args.json else json.dumps(out, indent=2))
        return 1
    _drive(args, out, plan, spec, policy, arms, goal)
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0 if out['success'] else 1


def _drive(args: argparse.Namespace, out: dict, plan: object, spec: object, policy: object,
           arms: object, goal: np.ndarray) -> None:
    """The policy's episode on the plan (guarded unless ``--no-guard``); results into ``out``."""
    from origami_ros.design.rollout import run_policy  # noqa: PLC0415
    from origami_ros.guard.command_guard import guard_for_task  # noqa: PLC0415
    from origami_ros.guard.settings import load_guard_settings  # noqa: PLC0415
    guard = None if args.no_guard else guard_for_task(spec, *load_guard_settings(),
                                                      model=arms.model if arms else None)
    out['guard'] = guard.settings() if guard is not None else None
    if arms:
        out['arm'], out['controller_arm'] = arms.true.name, arms.controller.name
    r = run_policy(policy, [plan], spec, guard=guard,
                   arrive_steps=0 if args.full_episode else ARRIVAL_HOLD_STEPS,
                   true_arms=arms.arrays([plan.stiffness]) if arms else None,
                   model=arms.model if arms else None)
    steps = int(r['steps'][0])
    cmds = r['commands'][0, 1:steps + 1]
    collided = bool(r['collided'][0])
    out.update({'tendon_commands_mm': np.round(cmds, 4).tolist(),
                'final_tip_mm': np.round(r['final_tip'][0], 4).tolist(),
                'final_distance_mm': round(float(r['final_distance_mm'][0]), 4),
                'collided': collided, 'success': bool(r['success'][0]),
                'steps': steps,
                'done_reason': ('collision' if collided else
                                'arrived' if bool(r['arrived'][0]) else 'max_steps')})
    if args.plot or args.mcap:
        ep = _episode(r, plan, spec, steps)
        if args.plot:
            from origami_ros.evaluation.rollout import plot_episode  # noqa: PLC0415
            plot_episode(ep, args.plot,
                         title=f'{args.task}: goal {np.round(goal, 1).tolist()} mm, '
                               f'final distance {out["final_distance_mm"]:.2f} mm')
            out['plot'] = args.plot
        if args.mcap:
            from origami_ros.evaluation.offline_recording import write_offline_episode  # noqa: PLC0415
            write_offline_episode(ep, args.mcap, n_modules=spec.n_modules)
            out['mcap'] = args.mcap


def _episode(r: dict, plan: object, spec: object, steps: int):
    """The closed-loop run as an :class:`origami_ros.evaluation.rollout.Episode` (plot, MCAP)."""
    from origami_ros.design.tendon_paths import simulate_paths  # noqa: PLC0415
    from origami_ros.evaluation.rollout import Episode  # noqa: PLC0415
    from origami_ros.model import ForwardModel  # noqa: PLC0415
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
