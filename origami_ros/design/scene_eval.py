"""Held-out scenes: the planner beside a cross-entropy search, and the controllers after it.

Pure logic, no rclpy; results in ``docs/scenes.md``, "Results".

    python -m origami_ros.design.scene_eval --scenes 100 --seed 100 \
        --out docs/scenes/generated.json
    python -m origami_ros.design.scene_eval --task-walls two_obstacles --goals 40 --seed 2 \
        --out docs/scenes/two_obstacles.json

For every (scene, goal): the scene planner (:func:`~origami_ros.design.scene_plan.plan_in_scene`)
and, in the same run, :func:`~origami_ros.design.scene_plan.cem_plan`; then, on every goal the
planner finds feasible, each controller runs one episode of the training environment's dynamics
on the exact model in that scene (straight arm at D = 0, <= 5 mm per tendon a step, 100 steps, a
collision at any step ends it):

* ``model``: the model-based closed loop: the plan's tendon path proposed step by step, every
  command through the command guard (shield on the scene's boxes, terminal corrector on the
  measured tip); nothing learned, the scene enters only through the model;
* ``policy``: the task's any-goal policy (trained on its own walls, it does not see the boxes)
  with the plan's hint, through the same guard (what ``policy_node`` deploys);
* ``open_loop``: the plan's tendon path alone (no guard), for reference.

Time limits: ``--cpu-clock`` counts the planner's time limit (and its reported times) in this
process's CPU seconds instead of wall-clock seconds, so that a loaded machine measures the
planner, not the load (run with ``NUMBA_NUM_THREADS=1``, so that CPU time is one core's).

Success: final tip within 3 mm and no collision at any step. Reports the feasible fractions,
success and collisions of each controller over the planner-feasible goals, and the planner's
median / 95th-percentile plan time (CPU and wall clock); JSON written atomically.

Resumable: the ``--out`` file is rewritten after every item; a run given an ``--out`` that
already holds items continues after them, once it has checked that they were made with the
same settings (task, checkpoint, time limits, clock, controllers, planner seed, numba threads,
scene family or goal seed) and are the first items of this run (same scenes and goals, in
order). A mismatch is refused with the setting that differs (``--restart`` starts over). The
item count (``--scenes`` / ``--goals``) may grow: the first N goals of a seed are the same
whatever N. Each session's wall time and load are kept in ``sessions``.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from origami_ros.envs.core import ReachCore
from origami_ros.envs.scene import Scene, generated_scenes, task_scene
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel

from .cpu_clock import planner_clock_is_cpu, use_cpu_clock
from .rollout import guarded, run_open_loop, run_policy
from .scene_plan import cem_plan, plan_in_scene, spec_with_scene

if TYPE_CHECKING:
    from origami_ros.coopt.checkpoint import LoadedPolicy
    from origami_ros.envs.tasks import TaskSpec
    from origami_ros.guard.command_guard import CommandGuard

    from .plan import ReachPlan

CONTROLLERS = ('model', 'policy', 'open_loop')


def _guard(spec: TaskSpec) -> CommandGuard:
    from origami_ros.guard.command_guard import guard_for_task  # noqa: PLC0415 - lazy
    from origami_ros.guard.settings import load_guard_settings  # noqa: PLC0415
    return guard_for_task(spec, *load_guard_settings())


def run_plan_guarded(plan: ReachPlan, spec: TaskSpec, guard: CommandGuard | None) -> dict:
    """The model-based closed loop on one plan (module docstring): result as ``run_policy``."""
    core = ReachCore(spec, 1)
    core.set_stiffness(plan.stiffness[None])
    core.reset()
    core.goal[:] = plan.goal_mm
    path = plan.tendon_path
    K = len(path)

    def follow(t: int) -> np.ndarray:
        target = path[min(t + 1, K - 1)][None]
        return (target - core.d_cmd) / spec.action_max_mm

    act = guarded(core, follow, guard)
    collided, steps = False, 0
    tip = core.eq.tip_position[0].copy()
    for t in range(spec.max_steps):
        _, _, _, info = core.step(act(t))
        steps += 1
        tip = info['tip_position'][0].copy()
        if info['collision'][0]:          # a collision ends the episode (as the training env)
            collided = True
            break
    dist = float(np.linalg.norm(tip - plan.goal_mm))
    return {'final_tip': tip[None], 'final_distance_mm': np.array([dist]),
            'collided': np.array([collided]),
            'success': np.array([dist < spec.success_mm and not collided]),
            'steps': np.array([steps])}


def _plan_item(scene: Scene, goal: np.ndarray, spec: TaskSpec, item_seed: int,
               model: ForwardModel, time_limit_s: float, cem_time_s: float,
               use_task_library: bool) -> tuple[ReachPlan, dict]:
    """One item planned (and searched by the cross entropy): ``(plan, its row)``."""
    from origami_ros.design import plan_reach  # noqa: PLC0415

    w0 = time.perf_counter()
    if use_task_library:
        c0 = time.process_time()
        plan = plan_reach(goal, spec, seed=item_seed, time_limit_s=time_limit_s, model=model)
        plan.stats['cpu_s'] = time.process_time() - c0
    else:
        plan = plan_in_scene(goal, spec, seed=item_seed, time_limit_s=time_limit_s, model=model)
    plan_wall_s = time.perf_counter() - w0
    row = {'scene': scene.source, 'n_boxes': len(scene), 'goal_mm': goal.round(4).tolist(),
           'planner_seed': item_seed,
           'feasible': bool(plan.feasible), 'plan_s': round(plan.solve_s, 3),
           'plan_cpu_s': round(plan.stats['cpu_s'], 3),
           'plan_wall_s': round(plan_wall_s, 3),
           'plan_method': plan.method,
           'plan_final_distance_mm': round(float(plan.final_distance_mm), 4)}
    if cem_time_s > 0:
        c = cem_plan(goal, spec, seed=item_seed, cpu_limit_s=cem_time_s, model=model)
        row.update({'cem_feasible': c['feasible'], 'cem_s': round(c['solve_s'], 3),
                    'cem_cpu_s': round(c['cpu_s'], 3),
                    'cem_final_distance_mm': round(float(c['final_distance_mm']), 4)})
    return plan, row


def _drive_plan(plan: ReachPlan, spec: TaskSpec, controllers: Sequence[str],
                policy: LoadedPolicy | None) -> dict:
    """A feasible plan driven by each controller: ``{controller: its episode's row}``."""
    row = {}
    guard = _guard(spec) if {'model', 'policy'} & set(controllers) else None
    for name in controllers:
        if name == 'model':
            r = run_plan_guarded(plan, spec, guard)
        elif name == 'policy':
            r = run_policy(policy, [plan], spec, guard=_guard(spec))
        else:
            r = run_open_loop([plan], spec)
        row[name] = {'success': bool(r['success'][0]),
                     'final_distance_mm': round(float(r['final_distance_mm'][0]), 4),
                     'collided': bool(r['collided'][0]), 'steps': int(r['steps'][0])}
    return row


def evaluate_items(items: list[tuple[Scene, np.ndarray]], task: str = 'reach',
                   checkpoint: str | Path | None = None, time_limit_s: float = 10.0,
                   cem_time_s: float = 4.0, seed: int = 0, seed_step: int = 0,
                   controllers: Sequence[str] = CONTROLLERS,
                   use_task_library: bool = False, progress: bool = True,
                   partial_out: Path | None = None, done: list[dict] | None = None,
                   annotate: Callable[[dict], dict] | None = None) -> dict:
    """Plan and drive every ``(scene, goal)`` of ``items`` (module docstring).

    Args:
        items: list of ``(Scene, goal (3,) mm)``.
        task: the task whose episode settings, goal region and any-goal policy are used.
        checkpoint: any-goal checkpoint for ``policy`` (default the task's shipped one).
        time_limit_s: planner time limit a goal, s.
        cem_time_s: the cross-entropy search's CPU-time limit a goal, s (0: not run).
        seed: planner and search seed (of the first item).
        seed_step: item ``i`` is planned with seed ``seed + seed_step * i`` (1: each goal its
            own seed, as ``design/evaluate.py`` plans the tasks' goals; 0: one seed for all).
        controllers: which of :data:`CONTROLLERS` to run.
        use_task_library: plan with the task's own warm-start libraries (its walls), as
            ``plan_reach`` does, instead of the scene's (for the tasks' own walls).
        progress: one line per item on stderr.
        partial_out: rewrite this JSON file (atomically) after every item, so that a run cut
            short keeps what it measured.
        done: rows of the first items already measured (a resumed run, :func:`resume_rows`):
            kept as they are, and those items are not run again.
        annotate: called on the result (a dict) before every write and at the end, returns
            the dict to write (settings, command, sessions of a resumed run).

    Returns:
        ``{'summary': ..., 'items': [...]}`` (JSON-ready).
    """
    base = load_task(task)
    model = ForwardModel(n_modules=base.n_modules)
    policy = None
    if 'policy' in controllers:
        from origami_ros.coopt.checkpoint import load_policy  # noqa: PLC0415
        from origami_ros.locate import default_checkpoint  # noqa: PLC0415
        ck = checkpoint or default_checkpoint(task, 'any_goal')
        policy = load_policy(ck, n_modules=base.n_modules)
        checkpoint = str(ck)
    rows = list(done or [])
    n_done = len(rows)
    t_all = time.perf_counter()

    def result():
        res = {'summary': summarise(rows, controllers), 'items': rows, 'task': task,
                'checkpoint': checkpoint, 'time_limit_s': time_limit_s,
                'cem_cpu_s': cem_time_s, 'seed': seed,
                'wall_s': round(time.perf_counter() - t_all, 1),
                'load_avg': [round(v, 2) for v in os.getloadavg()],
                'numba_threads': os.environ.get('NUMBA_NUM_THREADS'),
                'clock': 'cpu' if planner_clock_is_cpu() else 'wall'}
        return annotate(res) if annotate is not None else res

    for i, (scene, goal) in enumerate(items):
        if i < n_done:
            continue
        spec = spec_with_scene(base, scene)
        goal = np.asarray(goal, dtype=float)
        item_seed = seed + seed_step * i
        plan, row = _plan_item(scene, goal, spec, item_seed, model, time_limit_s, cem_time_s,
                               use_task_library)
        if plan.feasible:
            row.update(_drive_plan(plan, spec, controllers, policy))
        rows.append(row)
        if partial_out is not None:
            _write(dict(result(), complete=False), Path(partial_out))
        if progress:
            msg = ' '.join(f'{k}={row[k]["success"]}' for k in controllers if k in row)
            print(f'[{i + 1}/{len(items)}] {scene.source}: feasible={row["feasible"]} '
                  f'({row["plan_s"]:.2f} s) cem={row.get("cem_feasible")} {msg}',
                  file=sys.stderr, flush=True)
    return dict(result(), complete=True)


def summarise(rows: list[dict], controllers: Sequence[str] = CONTROLLERS) -> dict:
    """Feasible fractions, per-controller success / collisions, plan times."""
    n = len(rows)
    feas = [r for r in rows if r['feasible']]
    plan_s = np.array([r['plan_s'] for r in rows]) if rows else np.zeros(0)
    cpu_s = np.array([r['plan_cpu_s'] for r in rows]) if rows else np.zeros(0)
    out = {'n': n, 'planner_feasible': len(feas),
           'planner_feasible_fraction': len(feas) / n if n else None,
           'plan_s_median': float(np.median(plan_s)) if n else None,
           'plan_s_p95': float(np.percentile(plan_s, 95)) if n else None,
           'plan_cpu_s_median': float(np.median(cpu_s)) if n else None,
           'plan_cpu_s_p95': float(np.percentile(cpu_s, 95)) if n else None,
           'plan_s_median_feasible': (float(np.median([r['plan_s'] for r in feas]))
                                      if feas else None)}
    wall = np.array([r['plan_wall_s'] for r in rows if 'plan_wall_s' in r])
    if len(wall):                 # wall clock of the plan (runs before it did not record it)
        out.update({'plan_wall_s_n': len(wall), 'plan_wall_s_median': float(np.median(wall)),
                    'plan_wall_s_p95': float(np.percentile(wall, 95))})
    if rows and 'cem_feasible' in rows[0]:
        cem = sum(r['cem_feasible'] for r in rows)
        out.update({'cem_feasible': cem, 'cem_feasible_fraction': cem / n,
                    'either_feasible': sum(r['feasible'] or r['cem_feasible'] for r in rows),
                    'cem_only_feasible': sum(r['cem_feasible'] and not r['feasible']
                                             for r in rows)})
    for c in controllers:
        got = [r[c] for r in feas if c in r]
        if not got:
            continue
        d = np.array([g['final_distance_mm'] for g in got])
        out[c] = {'success': sum(g['success'] for g in got), 'n': len(got),
                  'success_rate': sum(g['success'] for g in got) / len(got),
                  'collisions': sum(g['collided'] for g in got),
                  'median_final_distance_mm': float(np.median(d)),
                  'p95_final_distance_mm': float(np.percentile(d, 95))}
    return out


#: The settings a resumed run must share with the file it continues (module docstring).
RESUME_KEYS = ('mode', 'source_seed', 'scene_file', 'task', 'checkpoint_sha256', 'time_limit_s',
               'cem_cpu_s', 'seed', 'clock', 'numba_threads', 'controllers', 'task_library')


class ResumeError(ValueError):
    """An ``--out`` file that this run may not continue (the message says why)."""


def checkpoint_id(ck: str | Path | None) -> str | None:
    """The checkpoint as the files' digest (a path moves with the checkout, the weights do not)."""
    if ck is None:
        return None
    p = Path(ck)
    files = sorted(f for f in p.rglob('*') if f.is_file()) if p.is_dir() else [p]
    h = hashlib.sha256()
    for f in files:
        h.update(f.relative_to(p).as_posix().encode() if p.is_dir() else b'')
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def _legacy_settings(prev: dict) -> dict:
    """Settings of a file written before ``settings`` was saved, from its other keys."""
    got = {k: prev[k] for k in ('task', 'time_limit_s', 'cem_cpu_s', 'seed', 'clock',
                                'numba_threads') if k in prev}
    ran = [r for r in prev.get('items') or [] if r.get('feasible')]
    if ran:                       # the controllers are in the rows of the feasible goals
        got['controllers'] = [c for c in CONTROLLERS if any(c in r for r in ran)]
    return got


def resume_rows(prev: dict, settings: dict,
                items: list[tuple[Scene, np.ndarray]]) -> list[dict]:
    """The rows of ``prev`` (an earlier run's JSON) this run may keep, else :class:`ResumeError`.

    Every setting of :data:`RESUME_KEYS` that ``prev`` records must equal this run's (a file
    from before ``settings`` was saved is checked on the keys it has), and its items must be
    this run's first items: same scene source, number of boxes and goal (to 1e-4 mm).
    """
    old = prev.get('settings') or _legacy_settings(prev)
    for k in RESUME_KEYS:
        if k in old and k in settings and old[k] != settings[k]:
            raise ResumeError(f'{k} differs: the file has {old[k]!r}, this run {settings[k]!r}')
    rows = list(prev.get('items') or [])
    if len(rows) > len(items):
        raise ResumeError(f'the file has {len(rows)} items, this run only {len(items)} '
                          '(give at least as many --scenes / --goals)')
    for i, (row, (scene, goal)) in enumerate(zip(rows, items)):
        g = np.round(np.asarray(goal, dtype=float), 4)
        if (row.get('scene') != scene.source or row.get('n_boxes') != len(scene)
                or not np.allclose(row.get('goal_mm'), g, atol=1e-4, rtol=0)):
            raise ResumeError(f'item {i} differs: the file has {row.get("scene")} goal '
                              f'{row.get("goal_mm")}, this run {scene.source} goal {g.tolist()}')
    return rows


def markdown(results: dict[str, dict]) -> str:
    """One table row per result file (``{label: scene_eval JSON}``), for ``docs/``."""
    head = ('| run | scenes / goals | planner feasible | CEM feasible (either) | model-based '
            'loop | policy + guard | open loop | plan CPU s median (p95) | plan wall s median '
            '(p95), of |')
    rows = [head, '|---|---|---|---|---|---|---|---|---|']

    def ctl(s: dict, c: str) -> str:
        if c not in s:
            return '-'
        x = s[c]
        return (f"{x['success']}/{x['n']} ({100 * x['success_rate']:.1f} %), "
                f"{x['collisions']} coll.")

    def wall(s: dict) -> str:   # wall clock of the plans that recorded it (the later sessions)
        if 'plan_wall_s_median' not in s:
            return '-'
        return (f"{s['plan_wall_s_median']:.2f} ({s['plan_wall_s_p95']:.2f}), "
                f"{s['plan_wall_s_n']}")
    for label, res in results.items():
        s = res['summary']
        cem = (f"{s['cem_feasible']}/{s['n']} ({s['either_feasible']})" if 'cem_feasible' in s
               else '-')
        rows.append(f"| {label} | {s['n']} | {s['planner_feasible']}/{s['n']} "
                    f"({100 * s['planner_feasible_fraction']:.1f} %) | {cem} | "
                    f"{ctl(s, 'model')} | {ctl(s, 'policy')} | {ctl(s, 'open_loop')} | "
                    f"{s['plan_cpu_s_median']:.2f} ({s['plan_cpu_s_p95']:.2f}) | {wall(s)} |")
    return '\n'.join(rows) + '\n'


def _git_commit() -> str | None:
    """The source tree's commit (a resumed run may run on a later one; recorded per session)."""
    import subprocess  # noqa: PLC0415

    try:
        return subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=Path(__file__).parent,
                              capture_output=True, text=True, timeout=10,
                              check=True).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def _write(obj: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + '.partial')
    tmp.write_text(json.dumps(obj, indent=1) + '\n')
    tmp.replace(path)


def build_parser() -> argparse.ArgumentParser:
    """The command line's parser (module docstring)."""
    ap = argparse.ArgumentParser(prog='python -m origami_ros.design.scene_eval',
                                 description=__doc__.split('\n')[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument('--scenes', type=int, help='generated scenes (family --seed)')
    src.add_argument('--task-walls', help="a task's own walls as the scene, --goals goals")
    src.add_argument('--scene', help='one scene file, --goals goals of the region')
    ap.add_argument('--seed', type=int, default=100, help='scene family / goal seed')
    ap.add_argument('--goals', type=int, default=40)
    ap.add_argument('--task', default='reach', help='episode settings, region and policy')
    ap.add_argument('--checkpoint', default=None)
    ap.add_argument('--time-limit', type=float, default=10.0)
    ap.add_argument('--cem-time', type=float, default=4.0,
                    help='CPU seconds of the cross-entropy search a goal')
    ap.add_argument('--controllers', default=','.join(CONTROLLERS))
    ap.add_argument('--planner-seeds', choices=('zero', 'goal'), default=None,
                    help="'zero': every item planned with seed 0; 'goal': item i with --seed + i, "
                         "as design/evaluate.py plans a task's goals (default for --task-walls; "
                         "'zero' otherwise)")
    ap.add_argument('--cpu-clock', action='store_true',
                    help='time limits and plan times in CPU seconds (module docstring)')
    ap.add_argument('--out', required=True,
                    help='JSON file; a run continues the items already in it (module docstring)')
    ap.add_argument('--restart', action='store_true',
                    help='start over instead of continuing the items already in --out')
    return ap


def _items(a: argparse.Namespace) -> tuple[str, bool, list]:
    """The parsed command line's ``(task, plan with the task's library, items)``."""
    task = a.task
    task_lib = False
    if a.scenes is not None:
        items = generated_scenes(a.scenes, a.seed)
    else:
        if a.task_walls:
            task, task_lib = a.task_walls, True
            scene = task_scene(task)
        else:
            from origami_ros.envs.scene import load_scene  # noqa: PLC0415
            scene = load_scene(a.scene)
        goals = load_task(task).goal_region.sample(np.random.default_rng(a.seed), a.goals)
        items = [(Scene(scene.boxes, source=f'{scene.source}#goal{i}'), g)
                 for i, g in enumerate(goals)]
    return task, task_lib, items


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    a = build_parser().parse_args(argv)
    if a.cpu_clock:
        use_cpu_clock()
    ctrl = tuple(c for c in a.controllers.split(',') if c)
    bad = set(ctrl) - set(CONTROLLERS)
    if bad:
        print(f'scene_eval: unknown controller(s) {sorted(bad)}; choose from {CONTROLLERS}',
              file=sys.stderr)
        return 2
    task, task_lib, items = _items(a)
    ck = a.checkpoint
    if 'policy' in ctrl and ck is None:
        from origami_ros.locate import default_checkpoint  # noqa: PLC0415
        ck = default_checkpoint(task, 'any_goal')
    per_goal = (a.planner_seeds or ('goal' if a.task_walls else 'zero')) == 'goal'
    seed0, step = (a.seed, 1) if per_goal else (0, 0)
    settings = {'mode': ('scenes' if a.scenes is not None
                         else 'task_walls' if a.task_walls else 'scene'),
                'source_seed': a.seed, 'task': task, 'time_limit_s': a.time_limit,
                'cem_cpu_s': a.cem_time, 'seed': seed0 if not step else f'{seed0} + item',
                'clock': 'cpu' if a.cpu_clock else 'wall',
                'numba_threads': os.environ.get('NUMBA_NUM_THREADS'),
                'controllers': list(ctrl), 'task_library': task_lib,
                'checkpoint_sha256': checkpoint_id(ck) if 'policy' in ctrl else None}
    if a.scene is not None:
        settings['scene_file'] = str(Path(a.scene).resolve())
    command = 'python -m origami_ros.design.scene_eval ' + ' '.join(
        sys.argv[1:] if argv is None else argv)
    out = Path(a.out)
    done, sessions = [], []
    if out.exists() and not a.restart:
        try:
            prev = json.loads(out.read_text())
            done = resume_rows(prev, settings, items)
        except (OSError, ValueError) as e:   # ResumeError, or not JSON
            print(f'scene_eval: will not continue {out}: {e}; give another --out, or '
                  '--restart to start over', file=sys.stderr)
            return 2
        sessions = prev.get('sessions') or [
            {'command': prev.get('command'), 'items': len(done), 'wall_s': prev.get('wall_s'),
             'load_avg': prev.get('load_avg')}]
        print(f'scene_eval: continuing {out}: {len(done)} of {len(items)} items done',
              file=sys.stderr, flush=True)
    this = {'command': command, 'first_item': len(done), 'started_utc': time.strftime(
        '%Y-%m-%dT%H:%M:%SZ', time.gmtime()), 'git_commit': _git_commit()}
    load0 = os.getloadavg()

    def annotate(res: dict) -> dict:
        now = dict(this, items=len(res['items']) - len(done), wall_s=res['wall_s'],
                   load_avg_start=[round(v, 2) for v in load0], load_avg_end=res['load_avg'])
        res.update(settings=settings, command=command, sessions=[*sessions, now],
                   wall_s=round(sum(x.get('wall_s') or 0 for x in [*sessions, now]), 1))
        return res

    res = evaluate_items(items, task=task, checkpoint=a.checkpoint, time_limit_s=a.time_limit,
                         cem_time_s=a.cem_time, seed=seed0, seed_step=step, controllers=ctrl,
                         use_task_library=task_lib, partial_out=out, done=done,
                         annotate=annotate)
    _write(res, out)
    print(json.dumps(res['summary'], indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
