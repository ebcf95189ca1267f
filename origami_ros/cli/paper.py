"""``origami-paper``: reproduce the paper's figures (``docs/spec/tasks.md``).

Subcommands live in the :data:`SUBCOMMANDS` registry; each entry gives its help text, a function
that adds its arguments to its sub-parser and a function that runs it (returning the exit code).
Add one with :func:`register_subcommand`.

``stiffness-demo --out DIR [--samples N] [--seed K]``: the two demonstrations of why stiffness
matters, on the 4-module model.

1. Same actuation, different stiffness, different motion: ``d1 = 128 t``,
   ``d2 = 100 sin(pi t / 2)``, ``d3 = 100 t^2`` for ``t`` from 0 to 1 in ``--points`` samples
   (both ends included; ``t = 0`` is the straight arm, the marked start point), each equilibrium
   continued quasi-statically from the previous one; designs S1, S2 = roll(S1, 1),
   S3 = roll(S1, 2). Writes ``trajectories.png``.
2. Different stiffness, different workspace: ``--samples`` tendon displacements drawn uniformly in
   ``[0, 170]^3`` mm (``numpy.random.default_rng(seed)``; the same draws for both designs), each
   solved from the straight arm with ``solve_batch`` in chunks; designs S4, S5. Writes
   ``workspace.png`` and reports each tip cloud's convex-hull volume (mm^3), computed from the
   converged solves only.

``metrics.json`` holds the final tips of S1-S3, the hull volumes and converged counts of S4/S5,
the sample count and the seed; ``demo_data.npz`` the trajectories and clouds. Every file is
written atomically (temporary file in DIR, then ``os.replace``).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from origami_ros.files import write_atomic
from origami_ros.units import D_MAX_MM

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure
    from numpy.typing import ArrayLike
    from tqdm import tqdm

    from origami_ros.model import ForwardModel

# --------------------------------------------------------------------------- the paper's designs
S1 = np.array([1.37, 1.65, 0.66, 1.30, 0.64, 0.97, 0.68, 2.28, 0.76, 0.42, 1.23, 1.06])
S2 = np.roll(S1, 1)
S3 = np.roll(S1, 2)
S4 = np.array([2.50, 0.80, 0.80] * 4)
S5 = np.array([0.80, 2.50, 0.80] * 3 + [2.50, 0.80, 0.80])
TRAJECTORY_DESIGNS = {'S1': S1, 'S2': S2, 'S3': S3}
WORKSPACE_DESIGNS = {'S4': S4, 'S5': S5}

N_MODULES = 4
DEFAULT_SAMPLES = 3000
DEFAULT_SEED = 0
DEFAULT_POINTS = 101
DEFAULT_CHUNK = 256


def actuation(t: ArrayLike) -> np.ndarray:
    """The demonstration's tendon displacements (mm) at times ``t`` -> (..., 3)."""
    t = np.asarray(t, dtype=float)
    return np.stack([128.0 * t, 100.0 * np.sin(np.pi * t / 2.0), 100.0 * t**2], axis=-1)


# --------------------------------------------------------------------------- atomic output
def write_json(path: str, obj: Any) -> None:
    """Write ``obj`` as JSON to ``path`` atomically."""
    write_atomic(path, lambda f: json.dump(obj, f, indent=2, sort_keys=False), mode='w')


def write_figure(path: str, fig: Figure) -> None:
    """Save a matplotlib figure as PNG to ``path`` atomically."""
    write_atomic(path, lambda f: fig.savefig(f, format='png', dpi=150, bbox_inches='tight'))


def write_npz(path: str, **arrays: ArrayLike) -> None:
    """Save arrays as a compressed ``.npz`` to ``path`` atomically."""
    write_atomic(path, lambda f: np.savez_compressed(f, **arrays))


# --------------------------------------------------------------------------- computation
def tip_trajectory(fm: ForwardModel, S: ArrayLike,
                   D_path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Quasi-static tip path: solve along ``D_path`` (T, 3), each from the previous equilibrium.

    Returns tips (T, 3) and converged flags (T,).
    """
    tips = np.empty((len(D_path), 3))
    conv = np.empty(len(D_path), dtype=bool)
    prev = None
    for i, D in enumerate(D_path):
        eq = fm.solve(D, S, start=prev)
        tips[i] = eq.tip_position
        conv[i] = bool(eq.converged)
        prev = eq
    return tips, conv


def sample_workspace(fm: ForwardModel, S: ArrayLike, D: np.ndarray, chunk: int = DEFAULT_CHUNK,
                     progress: tqdm | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Tips (B, 3) and converged flags (B,) for displacements ``D`` (B, 3), each solved cold."""
    S = np.asarray(S, dtype=float)
    tips = np.empty((len(D), 3))
    conv = np.empty(len(D), dtype=bool)
    for i in range(0, len(D), chunk):
        Dc = D[i:i + chunk]
        batch = fm.solve_batch(Dc, np.tile(S, (len(Dc), 1)), start=None)
        tips[i:i + len(Dc)] = np.asarray(batch.tip_position)
        conv[i:i + len(Dc)] = np.asarray(batch.converged, dtype=bool)
        if progress is not None:
            progress.update(len(Dc))
    return tips, conv


def hull_volume(points: np.ndarray) -> float:
    """Convex-hull volume (mm^3) of a point cloud; 0 for fewer than 4 or coplanar points."""
    from scipy.spatial import ConvexHull  # noqa: PLC0415 - lazy: only the workspace demo needs it
    pts = np.asarray(points, dtype=float)
    pts = pts[np.all(np.isfinite(pts), axis=-1)]
    if len(pts) < 4:
        return 0.0
    try:
        return float(ConvexHull(pts).volume)
    except Exception:  # scipy.spatial.QhullError: degenerate (flat) cloud
        return 0.0


# --------------------------------------------------------------------------- figures
def _figure():
    # lazy: plotting only when figures are drawn
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
    from matplotlib.figure import Figure  # noqa: PLC0415
    fig = Figure(figsize=(7.5, 6.5))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection='3d')
    ax.set_xlabel('x (mm)')
    ax.set_ylabel('y (mm)')
    ax.set_zlabel('z (mm)')
    return fig, ax


def _equal_aspect(ax: Axes, pts: np.ndarray) -> None:
    lo = pts.min(axis=0)
    hi = pts.max(axis=0)
    span = np.maximum(hi - lo, 1e-6)
    ax.set_box_aspect(tuple(span / span.max()))


def plot_trajectories(traj: dict, start: np.ndarray) -> Any:
    """Demonstration 1: the tip trajectories of S1-S3 (name -> (T, 3) mm), start marked."""
    fig, ax = _figure()
    colours = {'S1': 'tab:blue', 'S2': 'tab:orange', 'S3': 'tab:green'}
    for name, tips in traj.items():
        ax.plot(tips[:, 0], tips[:, 1], tips[:, 2], '-', lw=2, color=colours.get(name),
                label=name)
        ax.scatter(*tips[-1], color=colours.get(name), marker='o', s=30)
    ax.scatter(*start, color='k', marker='*', s=120, label='start (straight arm)',
               depthshade=False)
    ax.set_title('Same actuation, different stiffness\n'
                 r'$d_1=128t,\ d_2=100\sin(\pi t/2),\ d_3=100t^2$ (mm)')
    ax.legend(loc='upper left')
    _equal_aspect(ax, np.concatenate(list(traj.values()) + [start[None]]))
    return fig


def plot_workspace(clouds: dict, volumes: dict) -> Any:
    """Demonstration 2: tip point clouds of S4 / S5 (name -> (M, 3) mm) with hull volumes."""
    fig, ax = _figure()
    colours = {'S4': 'tab:blue', 'S5': 'tab:red'}
    for name, pts in clouds.items():
        ax.scatter(pts[:, 0], pts[:, 1], pts[:, 2], s=2, alpha=0.35, color=colours.get(name),
                   label=f'{name}: hull {volumes[name] / 1e3:.1f} cm$^3$ ({len(pts)} pts)',
                   depthshade=False)
    ax.set_title('Different stiffness, different workspace')
    leg = ax.legend(loc='upper left', markerscale=5)
    for h in leg.legend_handles:
        h.set_alpha(1.0)
    allpts = np.concatenate([p for p in clouds.values() if len(p)] or [np.zeros((1, 3))])
    _equal_aspect(ax, allpts)
    return fig


# --------------------------------------------------------------------------- the demo
def stiffness_demo(out: str, samples: int = DEFAULT_SAMPLES, seed: int = DEFAULT_SEED,
                   points: int = DEFAULT_POINTS, chunk: int = DEFAULT_CHUNK,
                   progress: bool = True, model: ForwardModel | None = None) -> dict:
    """Run both demonstrations, write the figures, data and ``metrics.json`` to ``out``.

    Returns the metrics dictionary.
    """
    if samples < 1:
        raise ValueError(f'samples: must be >= 1, got {samples}')
    if points < 2:
        raise ValueError(f'points: must be >= 2, got {points}')
    if model is None:
        from origami_ros.model import ForwardModel  # noqa: PLC0415 - lazy: numba start-up
        model = ForwardModel(n_modules=N_MODULES)
    fm = model
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()

    # 1. trajectories ---------------------------------------------------------------
    t = np.linspace(0.0, 1.0, points)
    D_path = actuation(t)
    traj, traj_conv = {}, {}
    for name, S in TRAJECTORY_DESIGNS.items():
        traj[name], traj_conv[name] = tip_trajectory(fm, S, D_path)
    start = traj['S1'][0]
    t1 = time.perf_counter()

    # 2. workspace ------------------------------------------------------------------
    rng = np.random.default_rng(seed)
    D = rng.uniform(0.0, D_MAX_MM, size=(samples, 3))
    clouds, conv = {}, {}
    bar = None
    if progress:
        from tqdm import tqdm  # noqa: PLC0415 - lazy: only with a progress bar
        bar = tqdm(total=samples * len(WORKSPACE_DESIGNS), desc='workspace samples',
                   unit='solve', file=sys.stderr)
    try:
        for name, S in WORKSPACE_DESIGNS.items():
            if bar is not None:
                bar.set_postfix_str(name)
            clouds[name], conv[name] = sample_workspace(fm, S, D, chunk=chunk, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    t2 = time.perf_counter()
    volumes = {name: hull_volume(clouds[name][conv[name]]) for name in clouds}

    # figures, data, metrics ------------------------------------------------------------
    write_figure(os.path.join(out, 'trajectories.png'), plot_trajectories(traj, start))
    write_figure(os.path.join(out, 'workspace.png'),
                 plot_workspace({k: clouds[k][conv[k]] for k in clouds}, volumes))
    write_npz(os.path.join(out, 'demo_data.npz'), t=t, D_path=D_path,
              **{f'trajectory_{k}': v for k, v in traj.items()},
              **{f'trajectory_converged_{k}': v for k, v in traj_conv.items()},
              D_samples=D, **{f'tips_{k}': v for k, v in clouds.items()},
              **{f'converged_{k}': v for k, v in conv.items()})

    final_tips = {k: v[-1].tolist() for k, v in traj.items()}
    metrics = {
        'n_modules': N_MODULES,
        'final_tips_mm': final_tips,
        'start_tip_mm': start.tolist(),
        'final_tip_separation_mm': {
            f'{a}-{b}': float(np.linalg.norm(traj[a][-1] - traj[b][-1]))
            for a, b in (('S1', 'S2'), ('S1', 'S3'), ('S2', 'S3'))},
        'trajectory_points': int(points),
        'trajectory_converged': {k: bool(v.all()) for k, v in traj_conv.items()},
        'hull_volume_mm3': volumes,
        'samples': int(samples),
        'seed': int(seed),
        'n_converged': {k: int(v.sum()) for k, v in conv.items()},
        'stiffness': {k: v.tolist() for k, v in {**TRAJECTORY_DESIGNS,
                                                  **WORKSPACE_DESIGNS}.items()},
        'actuation': 'd1 = 128 t, d2 = 100 sin(pi t / 2), d3 = 100 t^2, t in [0, 1]',
        'workspace_sampling': f'D ~ U[0, {D_MAX_MM:g}]^3 mm, numpy default_rng(seed), '
                              'each solved from the straight arm',
        'seconds': {'trajectories': round(t1 - t0, 3), 'workspace': round(t2 - t1, 3)},
    }
    write_json(os.path.join(out, 'metrics.json'), metrics)
    return metrics


def _add_stiffness_demo(p: argparse.ArgumentParser) -> None:
    p.add_argument('--out', required=True, help='output directory')
    p.add_argument('--samples', type=int, default=DEFAULT_SAMPLES,
                   help=f'workspace samples per design (default {DEFAULT_SAMPLES})')
    p.add_argument('--seed', type=int, default=DEFAULT_SEED,
                   help=f'seed of the workspace samples (default {DEFAULT_SEED})')
    p.add_argument('--points', type=int, default=DEFAULT_POINTS,
                   help=f'samples of t along each trajectory (default {DEFAULT_POINTS})')
    p.add_argument('--chunk', type=int, default=DEFAULT_CHUNK,
                   help=f'batch size of solve_batch (default {DEFAULT_CHUNK})')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')


def _run_stiffness_demo(args: argparse.Namespace) -> int:
    m = stiffness_demo(args.out, samples=args.samples, seed=args.seed, points=args.points,
                       chunk=args.chunk, progress=not args.no_progress)
    summary = {k: m[k] for k in ('final_tips_mm', 'hull_volume_mm3', 'n_converged', 'samples',
                                 'seed')}
    print(json.dumps(summary, indent=2))
    print(f'wrote {os.path.join(args.out, "trajectories.png")}, '
          f'{os.path.join(args.out, "workspace.png")}, {os.path.join(args.out, "metrics.json")}')
    return 0


# --------------------------------------------------------------------------- registry / main
@dataclass(frozen=True)
class Subcommand:
    """One ``origami-paper`` subcommand: help text, argument adder, runner."""

    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


SUBCOMMANDS: dict[str, Subcommand] = {}


def register_subcommand(name: str, help: str,
                        add_arguments: Callable[[argparse.ArgumentParser], None],
                        run: Callable[[argparse.Namespace], int]) -> None:
    """Add a subcommand to ``origami-paper``."""
    SUBCOMMANDS[name] = Subcommand(help, add_arguments, run)


register_subcommand('stiffness-demo',
                    'the two stiffness demonstrations (trajectories, workspace), 4 modules',
                    _add_stiffness_demo, _run_stiffness_demo)


# paper_coopt imports only the standard library and numpy at module level (its heavy imports
# are inside its functions), so it can be registered directly.
from . import paper_coopt  # noqa: E402

register_subcommand('coopt',
                    'results table, training curves and trajectories of the shipped checkpoints',
                    paper_coopt.add_arguments, paper_coopt.run)
register_subcommand('robustness',
                    'success, distance and collisions under stiffness / force-limit error, '
                    'every shipped checkpoint',
                    paper_coopt.add_robustness_arguments, paper_coopt.run_robustness)
register_subcommand('reachability',
                    'closest tip-goal distance over sampled displacements for each shipped design',
                    paper_coopt.add_reachability_arguments, paper_coopt.run_reachability)


def build_parser() -> argparse.ArgumentParser:
    """The ``origami-paper`` parser with every registered subcommand."""
    parser = argparse.ArgumentParser(prog='origami-paper',
                                     description="Reproduce the paper's figures.")
    sub = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')
    for name, cmd in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=cmd.help, description=cmd.help)
        cmd.add_arguments(p)
        p.set_defaults(_run=cmd.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``origami-paper``."""
    args = build_parser().parse_args(argv)
    return int(args._run(args) or 0)


if __name__ == '__main__':
    sys.exit(main())
