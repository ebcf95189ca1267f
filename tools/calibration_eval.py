"""Any-goal success on true arms far from nominal: nominal, fitted or exact controller file.

Issue 21 item 5. The controller's arm file is the nominal one, the fitted one (calibrated from a
synthetic recording of that arm) or the exact one (the true file).

    .venv/bin/python tools/calibration_eval.py --task two_obstacles --goals 24 \
        --arm-seeds 0 1 2 --out docs/calibration/eval_two_obstacles.json

For every arm seed: a true arm is drawn well outside nominal (:data:`origami_ros.calibration.
arms.WELL_OUTSIDE`: curve +-20 %, joints +-15 %, offsets +-2 mm, force limit +-20 %, kappa
+-30 %), the default excitation plan is run on it offline with sensor noise (0.5 mm tip, 0.5 degC,
2 % tension) and fitted from the nominal file. Then for each controller arm file (nominal,
fitted, exact) every held-out goal (the task's goal region, seed 2, as ``origami-eval
--robustness``) is planned on the controller's model (:func:`origami_ros.calibration.control.
controller_model`), the design is heated for on the controller's arm and the policy + command
guard (both on the controller's model) drive the *true* arm
(:func:`~origami_ros.calibration.control.true_arm_arrays`). Success: final distance below the
task's ``success_mm`` without collision; a goal the controller cannot plan counts as a miss.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from origami_ros.calibration.arm_file import ArmFile, SensorNoise, load_arm
from origami_ros.calibration.arms import WELL_OUTSIDE, draw_arm
from origami_ros.calibration.control import controller_model, true_arm_arrays
from origami_ros.calibration.fit import fit_arm
from origami_ros.calibration.plan import make_plan
from origami_ros.calibration.synthetic import simulate_recording
from origami_ros.coopt.checkpoint import LoadedPolicy, load_policy
from origami_ros.design.plan import ReachPlan
from origami_ros.design.planner import plan_reach
from origami_ros.design.rollout import run_policy
from origami_ros.envs.tasks import TaskSpec, load_task
from origami_ros.guard.command_guard import guard_for_task
from origami_ros.guard.settings import load_guard_settings
from origami_ros.locate import default_checkpoint

NOISE = SensorNoise(tip_noise_mm=0.5, temperature_noise_c=0.5, tension_noise_rel=0.02)


def _plans(goals: np.ndarray, spec: TaskSpec, arm: ArmFile, seed: int) -> list[ReachPlan]:
    fm = controller_model(arm)
    return [plan_reach(g, spec, seed=seed, time_limit_s=10.0, model=fm) for g in goals]


def _run(policy: LoadedPolicy, spec: TaskSpec, plans: list[ReachPlan], true: ArmFile,
         ctrl: ArmFile) -> dict:
    ok = [i for i, p in enumerate(plans) if p.feasible]
    out = {'goals': len(plans), 'planned': len(ok)}
    if not ok:
        return {**out, 'success': 0, 'success_rate': 0.0}
    fp = [plans[i] for i in ok]
    fm = controller_model(ctrl)
    guard = guard_for_task(spec, *load_guard_settings(), model=fm)
    arms = true_arm_arrays(true, ctrl, np.array([p.stiffness for p in fp]))
    r = run_policy(policy, fp, spec, guard=guard, true_arms=arms, model=fm)
    succ = int(np.sum(r['success']))
    return {**out, 'success': succ, 'success_rate': succ / len(plans),
            'collisions': int(np.sum(r['collided'])),
            'final_distance_median_mm': float(np.median(r['final_distance_mm'])),
            'per_goal': _per_goal(len(plans), ok, r)}


def _per_goal(n: int, ok: list, r: dict) -> list:
    """One entry per goal (None: the controller found no plan), for the diagnosis of a miss.

    Else the final distance, success and collision of its episode.
    """
    out: list = [None] * n
    for j, i in enumerate(ok):
        out[i] = {'final_distance_mm': round(float(r['final_distance_mm'][j]), 3),
                  'success': bool(r['success'][j]), 'collided': bool(r['collided'][j])}
    return out


def _write(a: argparse.Namespace, argv: list[str] | None, ck: str | Path, rows: list,
           t0: float, partial: bool) -> dict:
    """Write the results so far (atomically); returns the summary.

    Called after every controller of every arm: a run stopped midway keeps what it measured
    (``partial`` says the run had not finished).
    """
    summary = {}
    for label in ('nominal', 'fitted', 'exact'):
        done = [r[label] for r in rows if label in r]
        s = sum(d['success'] for d in done)
        n = sum(d['goals'] for d in done)
        summary[label] = {'success': s, 'episodes': n, 'success_rate': s / n if n else None}
    res = {'command': 'python tools/calibration_eval.py ' + ' '.join(argv or sys.argv[1:]),
           'partial': partial, 'task': a.task, 'checkpoint': str(ck), 'goals': a.goals,
           'arm_seeds': a.arm_seeds, 'spread': WELL_OUTSIDE.__dict__, 'summary': summary,
           'rows': rows, 'wall_s': round(time.time() - t0, 1)}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + '.tmp')
    tmp.write_text(json.dumps(res, indent=1))
    tmp.replace(out)
    return summary


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--task', default='two_obstacles')
    ap.add_argument('--goals', type=int, default=24)
    ap.add_argument('--arm-seeds', type=int, nargs='+', default=[0, 1, 2])
    ap.add_argument('--checkpoint', default=None)
    ap.add_argument('--out', default='docs/calibration/eval.json')
    a = ap.parse_args(argv)
    t0 = time.time()
    spec = load_task(a.task)
    ck = a.checkpoint or default_checkpoint(a.task, 'any_goal')
    policy = load_policy(ck, n_modules=spec.n_modules)
    goals = spec.goal_region.sample(np.random.default_rng(2), a.goals)
    nominal = load_arm()
    plan = make_plan(nominal)

    def log(s: str) -> None:
        print(f'[{time.time() - t0:7.1f} s] {s}', file=sys.stderr, flush=True)

    log(f'load average {os.getloadavg()}')
    log(f'{a.goals} held-out goals of {a.task}, checkpoint {ck}; planning on the nominal arm')
    nominal_plans = _plans(goals, spec, nominal, seed=0)
    rows = []
    for k in a.arm_seeds:
        true = replace(draw_arm(np.random.default_rng(1000 + k), spread=WELL_OUTSIDE,
                                name=f'true-{k}'), sensors=NOISE)
        rec = simulate_recording(plan, true, seed=k)
        fit = fit_arm([rec], nominal, allow_unidentifiable=True, name=f'fitted-{k}')
        log(f'arm {k}: fitted in {fit.seconds:.0f} s, held-out RMSE {fit.heldout_rmse_mm:.3f} '
            f'mm (floor {fit.noise_floor_mm:.3f}), unidentifiable {len(fit.unidentifiable)}')
        exact = replace(true, sensors=SensorNoise())
        row = {'arm_seed': k, 'true_arm': exact.to_dict(),
               'fit': {key: fit.summary()[key] for key in
                       ('heldout_rmse_mm', 'noise_floor_mm', 'unidentifiable', 'seconds')},
               'fitted_arm': fit.arm.to_dict()}
        rows.append(row)
        for label, ctrl, plans in (('nominal', nominal, nominal_plans),
                                   ('fitted', fit.arm, None), ('exact', exact, None)):
            plans = plans or _plans(goals, spec, ctrl, seed=0)
            row[label] = _run(policy, spec, plans, exact, ctrl)
            log(f'arm {k} controller {label}: {row[label]}')
            summary = _write(a, argv, ck, rows, t0, partial=True)
    summary = _write(a, argv, ck, rows, t0, partial=False)
    print(json.dumps(summary))
    return 0


if __name__ == '__main__':
    sys.exit(main())
