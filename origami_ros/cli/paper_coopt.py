"""``origami-paper coopt --checkpoints checkpoints --out DIR``: the co-optimisation results.

For every complete checkpoint ``<checkpoints>/<task>/<design>/`` it evaluates the
deterministic policy on the final design and writes ``results.md`` and ``results.json``
(task, design, success, final and minimum distance, collisions, steps trained, final
stiffness), ``curves.png`` (all training curves, one panel per task) and
``trajectory_<task>_<design>.png`` for each checkpoint.
"""
from __future__ import annotations

import argparse
import csv
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from tqdm import tqdm

from origami_ros.control.design_file import read_design_json
from origami_ros.coopt.checkpoint import is_complete, load_policy
from origami_ros.files import save_figure

# The heavier imports (matplotlib, the model / envs with numba) stay inside the functions that
# use them, so that origami-paper's other subcommands start without them.


def find_checkpoints(root: Path, any_goal: bool = False) -> Iterator[tuple[str, str, Path]]:
    """Complete checkpoints ``<root>/<task>/<design>/``: yields (task, design, path).

    The any-goal checkpoints (``design.json`` with ``any_goal``; ``<task>/any_goal``) are not
    the paper's fixed-goal results and are left out unless ``any_goal``
    (``python -m origami_ros.design.evaluate`` evaluates them; the robustness evaluation
    includes them).
    """
    for task_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        for d in sorted(p for p in task_dir.iterdir() if p.is_dir()):
            if is_complete(d) and (any_goal or not read_design_json(d).get('any_goal')):
                yield task_dir.name, d.name, d


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``origami-paper coopt``."""
    p.add_argument('--checkpoints', default='checkpoints',
                   help='root of <task>/<design>/ checkpoint dirs')
    p.add_argument('--out', required=True)


def run(args: argparse.Namespace) -> int:
    """``origami-paper coopt``: results table, curves and trajectory plots."""
    import matplotlib  # noqa: PLC0415 - lazy (see above)
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415 - after the backend is chosen

    from origami_ros.evaluation.rollout import plot_episode, run_episode  # noqa: PLC0415 - lazy

    root = Path(args.checkpoints)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    found = list(find_checkpoints(root)) if root.is_dir() else []
    if not found:
        print(f'origami-paper coopt: no complete checkpoints under {root}')
        return 2
    rows = []
    curves = {}
    for task, design, path in tqdm(found, desc='evaluating checkpoints'):
        pol = load_policy(path)
        ep = run_episode(pol)
        s = ep.summary()
        meta = read_design_json(path)
        plot_path = out / f'trajectory_{task}_{design}.png'
        plot_episode(ep, plot_path, title=f'{task} / {design}: {s["final_distance_mm"]:.1f} mm')
        rows.append({'task': task, 'design': design, 'success': s['success'],
                     'final_distance_mm': round(s['final_distance_mm'], 3),
                     'min_distance_mm': round(s['min_distance_mm'], 3),
                     'collisions': s['collisions'],
                     'timesteps': int(meta.get('timesteps', 0)),
                     'final_stiffness': [round(x, 3) for x in s['stiffness']],
                     'checkpoint': str(path), 'trajectory_plot': plot_path.name})
        with open(path / 'curve.csv') as f:
            data = [tuple(map(float, r)) for r in list(csv.reader(f))[1:]]
        curves.setdefault(task, {})[design] = np.array(data) if data else np.zeros((0, 5))

    (out / 'results.json').write_text(json.dumps(rows, indent=2))
    lines = [('| task | design | success | final distance (mm) | min distance (mm) | collisions | '
              'steps trained | final stiffness |'),
             '|---|---|---|---|---|---|---|---|']
    for r in rows:
        stiff = ', '.join(f'{x:.2f}' for x in r['final_stiffness'])
        lines.append(f"| {r['task']} | {r['design']} | {'yes' if r['success'] else 'no'} | "
                     f"{r['final_distance_mm']:.2f} | {r['min_distance_mm']:.2f} | "
                     f"{r['collisions']} | {r['timesteps']:,} | {stiff} |")
    (out / 'results.md').write_text('\n'.join(lines) + '\n')

    fig, axes = plt.subplots(1, len(curves), figsize=(5.5 * len(curves), 3.6), squeeze=False)
    for ax, (task, per) in zip(axes[0], curves.items()):
        for design, a in per.items():
            if len(a):
                ax.plot(a[:, 0], a[:, 1], label=design, lw=1.2)
        ax.set_title(task)
        ax.set_xlabel('environment steps')
        ax.set_ylabel('mean episode return')
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out / 'curves.png', dpi=110)
    plt.close(fig)
    print('\n'.join(lines))
    print(f'wrote {out}/results.md, results.json, curves.png and {len(rows)} trajectory plots')
    return 0


def add_reachability_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``origami-paper reachability``."""
    p.add_argument('--checkpoints', default='checkpoints')
    p.add_argument('--samples', type=int, default=1500)
    p.add_argument('--seed', type=int, default=1)
    p.add_argument('--out', required=True)


def run_reachability(args: argparse.Namespace) -> int:
    """Closest tip-goal distance over uniformly sampled displacements, per shipped design.

    Each sample is solved from the straight arm (quasi-static along the straight path), so the
    number is an estimate of how close the design can get at all, independent of any policy.
    """
    from origami_ros.envs.collision import in_collision  # noqa: PLC0415 - lazy (see above)
    from origami_ros.envs.tasks import load_task  # noqa: PLC0415 - lazy
    from origami_ros.model import ForwardModel  # noqa: PLC0415 - lazy

    fm = ForwardModel(5)
    rng = np.random.default_rng(args.seed)
    D = rng.uniform(0.0, fm.params.d_max, (args.samples, 3))
    rows = []
    for task, design, path in tqdm(list(find_checkpoints(Path(args.checkpoints))), desc='designs'):
        S = np.asarray(read_design_json(path)['stiffness'])
        spec = load_task(task)
        eq = fm.solve_batch(D, np.tile(S, (len(D), 1)))
        dist = np.linalg.norm(eq.tip_position - spec.goal, axis=1)
        coll = (in_collision(eq.plate_poses, spec.obstacles) if spec.obstacles
                else np.zeros(len(D), bool))
        ok = eq.converged
        free = ok & ~coll
        rows.append({'task': task, 'design': design, 'samples': int(len(D)),
                     'converged': int(ok.sum()), 'min_distance_mm': float(dist[ok].min()),
                     'min_distance_collision_free_mm': (float(dist[free].min()) if np.any(free)
                                                        else None)})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'reachability.json').write_text(json.dumps(rows, indent=2))
    for r in rows:
        print(f"{r['task']:14s} {r['design']:9s} closest {r['min_distance_mm']:7.1f} mm, "
              f"collision-free {r['min_distance_collision_free_mm']:7.1f} mm "
              f"({r['converged']}/{r['samples']} converged)")
    return 0


def add_robustness_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``origami-paper robustness``."""
    p.add_argument('--checkpoints', default='checkpoints',
                   help='root of <task>/<design>/ checkpoint dirs')
    p.add_argument('--episodes', type=int, default=32, help='episodes per perturbed level')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--goals', type=int, default=32,
                   help='any-goal checkpoints: held-out goals planned (seed 2); the '
                        'planner-feasible ones are the episodes of every level')
    p.add_argument('--arm-draws', type=int, default=1,
                   help='any-goal checkpoints: arms each goal meets per perturbed level')
    p.add_argument('--out', required=True)


def run_robustness(args: argparse.Namespace) -> int:
    """``origami-eval --robustness`` over every complete checkpoint under ``--checkpoints``.

    Every checkpoint twice on the same arms: the policy alone and ``+ guard`` (the command
    guard of :mod:`origami_ros.guard`); any-goal checkpoints on the planner-feasible
    plans of ``--goals`` held-out goals (seed 2).
    """
    from origami_ros.evaluation import robustness as rb  # noqa: PLC0415 - lazy (model, envs, torch)

    if args.arm_draws < 1:
        print(f'origami-paper robustness: --arm-draws must be >= 1, got {args.arm_draws}')
        return 2
    root = Path(args.checkpoints)
    found = list(find_checkpoints(root, any_goal=True)) if root.is_dir() else []
    if not found:
        print(f'origami-paper robustness: no complete checkpoints under {root}')
        return 2
    results = {}
    for task, design, path in tqdm(found, desc='robustness'):
        policy = load_policy(path)
        plans = rb.held_out_plans(task, args.goals, n_modules=policy.n_modules,
                                  progress=True) \
            if policy.design.get('any_goal') else None
        rows = rb.robustness_with_guard(policy, args.episodes, args.seed, plans=plans,
                                        arm_draws=args.arm_draws, progress=True)
        results[f'{task}/{design}'] = rows['policy']
        results[f'{task}/{design} + guard'] = rows['policy + guard']
        rb.write_report(results, Path(args.out))       # after each checkpoint: progress kept
    print((Path(args.out) / 'robustness.md').read_text())
    return 0
