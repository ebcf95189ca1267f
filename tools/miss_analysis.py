#!/usr/bin/env python3
r"""Why did the any-goal checkpoint miss? Each miss replayed against the true arm it ran on.

    python tools/miss_analysis.py --task two_obstacles --goals 64 --seed 1 --arm-draws 4 \
        --level '±0.05 abs' --out docs/robustness/miss_analysis_two_obstacles.json

Plans the held-out goals as ``origami-eval --robustness --goals G`` does (seed 2), runs the
task's any-goal checkpoint with the command guard on the level's arms (draw ``k`` seeded
``seed + level index + 100 k``, as ``--arm-draws``), and for every episode that missed asks
what any tendon command could have done on *that* arm (its true stiffness, force limit, joint
stiffness and tendon offsets; the design fixed): a bounded least squares (scipy) on the tip
error over the three commands, from the episode's last command, the plan's command and the
centre of the range, once without and once with the shield's clearance as a penalty
(``clearance + margin_mm`` of ``config/safety_shield.yaml``). Each miss is then

* ``out of reach``: no command found brings the tip within the success radius;
* ``only near a wall``: only commands closer to an obstacle than the shield allows do;
* ``controller``: a command with the shield's clearance does (the closed loop missed it).

A local search can miss a command that exists, so ``out of reach`` and ``only near a wall``
are upper bounds of what the arm can do found by this search, not proofs. Also reported: how
many misses were on goals the planner rated fragile before the arm moved
(``ReachPlan.rated_robust``). Prints one line per miss and a summary; writes JSON (atomic).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from origami_ros.coopt.checkpoint import load_policy, write_json
from origami_ros.design.rollout import _core_for, run_policy
from origami_ros.envs.collision import min_clearance
from origami_ros.envs.tasks import load_task
from origami_ros.paths import default_checkpoint
from origami_ros.robustness import ARM_DRAW_SEED_STRIDE, LEVELS, held_out_plans
from origami_ros.safety_shield import guard_for_task, load_guard_settings

PENALTY = 30.0   # residual per mm of clearance short of the penalty's aim (mm of tip error per mm)
PENALTY_AIM_MM = 0.1   # the penalty aims this far beyond the margin: a penalised optimum sits a
                       # little short of its aim, and only commands that keep the margin count


def best_commands(core, k: int, starts, margin_mm: float | None) -> tuple[float, float, list]:
    """Closest tip approach to arm ``k``'s goal over the commands on its true arm.

    Args:
        core: the rollout's core (true arm ``k``: stiffness, force limit, kappa, offsets).
        k: the arm.
        starts: commands (mm) the least squares starts from.
        margin_mm: None: obstacles ignored; else clearance beyond the collision clearance the
            command must keep (penalised below it).

    Returns:
        (distance mm, clearance mm beyond the collision clearance, command) of the best start.
    """
    spec = core.task
    d_max = spec.d_max_mm

    def solve(d):
        d_true = np.clip(np.clip(d, 0.0, d_max) + core.tendon_offset[k], 0.0, d_max)
        return core.physics.solve_batch(d_true[None], core.true_stiffness[k][None],
                                        force_limit=core.force_limit[k:k + 1],
                                        kappa=core.kappa[k:k + 1])

    def clearance(eq):
        if not spec.obstacles:
            return np.inf
        return float(min_clearance(eq.plate_poses, spec.obstacles,
                                   clearance=core.model.params.clearance)[0])

    def res(d):
        eq = solve(d)
        r = eq.tip_position[0] - core.goal[k]
        if margin_mm is None:
            return r
        return np.append(r, PENALTY * max(0.0, margin_mm + PENALTY_AIM_MM - clearance(eq)))

    best = (np.inf, np.nan, None)
    for d0 in starts:
        sol = least_squares(res, np.clip(d0, 0.0, d_max), bounds=(0.0, d_max),
                            diff_step=1e-3, max_nfev=150)
        eq = solve(sol.x)
        dist = float(np.linalg.norm(eq.tip_position[0] - core.goal[k]))
        clr = clearance(eq)
        ok = margin_mm is None or clr >= margin_mm
        if ok and dist < best[0]:
            best = (dist, clr, np.round(sol.x, 2).tolist())
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--task', required=True, choices=['reach', 'one_obstacle', 'two_obstacles'])
    ap.add_argument('--goals', type=int, default=64, help='held-out goals planned (seed 2)')
    ap.add_argument('--seed', type=int, default=1, help='seed of the drawn arms')
    ap.add_argument('--arm-draws', type=int, default=4, help='arms each goal meets')
    ap.add_argument('--level', default='±0.05 abs', choices=[lv[0] for lv in LEVELS[1:]])
    ap.add_argument('--checkpoint', default=None, help='default: checkpoints/<task>/any_goal')
    ap.add_argument('--out', required=True, help='JSON output')
    args = ap.parse_args(argv)
    if args.goals < 1 or args.arm_draws < 1:
        ap.error('--goals and --arm-draws must be >= 1')
    spec = load_task(args.task)
    policy = load_policy(args.checkpoint or default_checkpoint(args.task, 'any_goal'),
                         n_modules=spec.n_modules)
    shield, corrector = load_guard_settings()
    margin = shield.margin_mm if shield is not None else 0.0
    i = [lv[0] for lv in LEVELS].index(args.level)
    rnd = LEVELS[i][3]
    print(f'planning {args.goals} held-out {args.task} goals ...', flush=True)
    plans = held_out_plans(args.task, args.goals, n_modules=spec.n_modules)
    rated = np.array([p.rated_robust for p in plans])
    misses, episodes = [], 0
    for draw in range(args.arm_draws):
        seed = args.seed + i + ARM_DRAW_SEED_STRIDE * draw
        r = run_policy(policy, plans, spec, randomisation=rnd, seed=seed,
                       guard=guard_for_task(spec, shield, corrector))
        core = _core_for(plans, spec, hint=True, randomisation=rnd, seed=seed)   # same arms
        episodes += len(plans)
        for k in np.nonzero(~r['success'])[0]:
            starts = [r['commands'][k, -1], plans[k].tendon_path[-1], np.full(3, 85.0)]
            free = best_commands(core, k, starts, None)
            kept = best_commands(core, k, starts, margin) if spec.obstacles else free
            if free[0] >= spec.success_mm:
                why = 'out of reach'
            elif kept[0] >= spec.success_mm:
                why = 'only near a wall'
            else:
                why = 'controller'
            m = {'goal': int(k), 'draw': draw, 'final_distance_mm': float(
                r['final_distance_mm'][k]), 'collided': bool(r['collided'][k]),
                'rated_robust': bool(rated[k]),
                'scenario_score': plans[k].stats.get('scenario_score'),
                'best_any_mm': free[0], 'best_any_clearance_mm': free[1],
                'best_with_margin_mm': kept[0], 'why': why}
            misses.append(m)
            print(f"goal {k:3d} draw {draw}: final {m['final_distance_mm']:5.2f} mm, rated "
                  f"{'robust ' if m['rated_robust'] else 'fragile'}; best command "
                  f"{free[0]:5.2f} mm (clearance {free[1]:.2f}), with the shield's clearance "
                  f"{kept[0]:5.2f} mm -> {why}", flush=True)
    count = {w: sum(m['why'] == w for m in misses)
             for w in ('out of reach', 'only near a wall', 'controller')}
    summary = {'task': args.task, 'level': args.level, 'goals': len(plans),
               'arm_draws': args.arm_draws, 'episodes': episodes, 'misses': len(misses),
               'by_cause': count,
               'misses_on_goals_rated_fragile': sum(not m['rated_robust'] for m in misses),
               'goals_rated_fragile': int((~rated).sum()),
               'shield_clearance_mm': margin, 'misses_detail': misses}
    print(f"{args.task} {args.level}: {len(misses)} misses in {episodes} episodes; "
          + ', '.join(f'{v} {w}' for w, v in count.items())
          + f"; {summary['misses_on_goals_rated_fragile']} on the "
          f"{summary['goals_rated_fragile']} goals rated fragile", flush=True)
    write_json(Path(args.out), summary)
    return 0


if __name__ == '__main__':
    sys.exit(main())
