"""Design library: seeded (S, D, tip) triples that warm-start the planner (no rclpy).

Every entry is a design ``S`` (3N,) and final displacements ``D`` (3,) mm whose straight tendon
path from ``D = 0`` (5 mm steps) is collision-free for the task and ends with the tip at
``tip`` (3,) mm, near the task's goal region. The shipped libraries
(``origami_ros/design/data/<task>_n<N>.npz``) are built by :func:`build_library`
(``python -m origami_ros.design.library --task T``), deterministic given the seed:

1. ``n_seed_goals`` uniform goals in the region are solved by CMA-ES over (S, D) (the slow,
   global search; a few seconds a goal), every collision-free candidate it simulates whose tip
   lies within ``margin_mm`` of the region is kept;
2. the entries are spread over the region as in an RRT: for random goals in the region the
   nearest entry (by tip) is perturbed (Gaussian in (S, D), clipped to the bounds), simulated
   and kept under the same rule, until ``n_entries`` are collected;
3. entries are thinned so that no two tips are closer than ``min_spacing_mm``.

The **robust libraries** (``<task>_n<N>_robust.npz``, ``--force-margin 0.2 --clearance 1.0``)
warm-start the planner's robust stage (:mod:`origami_ros.design.planner`, "Robust plans"):
the same construction on motors whose force limit is ``(1 - force_margin)`` of the model's,
keeping only entries whose straight path stays ``clearance`` mm beyond the collision
clearance. Their ``displacement`` is what those weaker motors achieve (a stalled tendon's
command pulled back to its achieved displacement), so on the real motors every tendon of an
entry is taut with at least ``force_margin`` of the force limit to spare.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree
from tqdm import tqdm

from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel

from .search import GoalSearch
from .tendon_paths import pad_paths, simulate_paths, waypoint_path

DATA_DIR = Path(__file__).resolve().parent / 'data'


@dataclass
class DesignLibrary:
    """Warm starts for the planner.

    Attributes:
        stiffness: (M, 3N) designs.
        displacement: (M, 3) final tendon displacements, mm.
        tip: (M, 3) simulated tips at the end of the straight path, mm.
        task: task name the entries are collision-free for.
    """

    stiffness: np.ndarray
    displacement: np.ndarray
    tip: np.ndarray
    task: str

    def __post_init__(self) -> None:
        self._tree = cKDTree(self.tip) if len(self.tip) else None

    def __len__(self) -> int:
        return len(self.tip)

    def nearest(self, goal: np.ndarray, k: int) -> np.ndarray:
        """Indices of the (at most) ``k`` entries whose tips are nearest ``goal`` (3,) mm."""
        k = min(int(k), len(self))
        _, idx = self._tree.query(np.asarray(goal, dtype=np.float64), k=k)
        return np.atleast_1d(idx)

    def save(self, path: Path) -> None:
        """Write the library as ``.npz`` atomically (temporary file + rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + '.partial.npz')
        np.savez_compressed(tmp, stiffness=self.stiffness.astype(np.float32),
                            displacement=self.displacement.astype(np.float32),
                            tip=self.tip.astype(np.float32), task=np.array(self.task))
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> DesignLibrary:
        """Read a library written by :meth:`save`."""
        with np.load(path) as z:
            return cls(stiffness=z['stiffness'].astype(np.float64),
                       displacement=z['displacement'].astype(np.float64),
                       tip=z['tip'].astype(np.float64), task=str(z['task']))


_CACHE: dict = {}


def library_path(task: str, n_modules: int, robust: bool = False) -> Path:
    """Where the shipped (robust) library of ``task`` for ``n_modules`` modules lives."""
    return DATA_DIR / f'{task}_n{n_modules}{"_robust" if robust else ""}.npz'


def load_library(task: str, n_modules: int, robust: bool = False) -> DesignLibrary | None:
    """The shipped (robust) library (cached), or None when there is none for this task and N."""
    key = (task, n_modules, robust)
    if key not in _CACHE:
        p = library_path(task, n_modules, robust)
        _CACHE[key] = DesignLibrary.load(p) if p.is_file() else None
    return _CACHE[key]


def _in_box(tip: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float) -> np.ndarray:
    return np.all((tip >= lo - margin) & (tip <= hi + margin), axis=1)


def _thin(tip: np.ndarray, min_spacing_mm: float) -> np.ndarray:
    """Which entries to keep: the first of every cluster of tips closer than ``min_spacing_mm``."""
    tree = cKDTree(tip)
    taken = np.zeros(len(tip), dtype=bool)
    dropped = np.zeros(len(tip), dtype=bool)
    for i in range(len(tip)):
        if dropped[i]:
            continue
        taken[i] = True
        for j in tree.query_ball_point(tip[i], min_spacing_mm):
            if j != i:
                dropped[j] = True
    return taken


def build_library(task: str, n_modules: int = 5, seed: int = 0, n_seed_goals: int = 24,
                  n_entries: int = 4000, margin_mm: float = 10.0, min_spacing_mm: float = 0.5,
                  cma_time_s: float = 6.0, progress: bool = True, force_margin: float = 0.0,
                  clearance_mm: float = 0.0) -> DesignLibrary:
    """Build a task's library (see the module docstring).

    Args:
        task: task name.
        n_modules: number of modules N.
        seed: random seed (goals, CMA-ES, perturbations).
        n_seed_goals: goals solved by CMA-ES in stage 1.
        n_entries: entries to collect before thinning.
        margin_mm: how far outside the goal region a tip may lie and still be kept.
        min_spacing_mm: thinning distance between tips.
        cma_time_s: time limit of each stage-1 CMA-ES search, s.
        progress: show a progress bar.
        force_margin: build on motors ``(1 - force_margin)`` as strong (robust library; the
            stored displacements are the achieved ones).
        clearance_mm: keep only paths this far beyond the collision clearance, mm.

    Returns:
        The library (not saved).
    """
    spec = load_task(task, n_modules=n_modules)
    model = ForwardModel(n_modules=n_modules)
    if force_margin > 0.0:
        model = ForwardModel(n_modules=n_modules, params=replace(
            model.params, force_limit=model.params.force_limit * (1.0 - force_margin)))
    p = model.params
    nS = model.n_stiffness
    lo, hi = spec.goal_region.lo, spec.goal_region.hi
    rng = np.random.default_rng(seed)
    S_all, D_all, tip_all = [], [], []

    def keep(S: np.ndarray, D: np.ndarray) -> int:
        eq, mc, conv = simulate_paths(model, S, pad_paths([waypoint_path(d) for d in D]),
                                      spec.obstacles, p.clearance)
        ok = conv & (mc > clearance_mm) & _in_box(eq.tip_position, lo, hi, margin_mm)
        S_all.append(S[ok])
        D_all.append(np.asarray(eq.tendon_displacement)[ok] if force_margin > 0.0 else D[ok])
        tip_all.append(eq.tip_position[ok])
        return int(ok.sum())

    goals = spec.goal_region.sample(rng, n_seed_goals)
    bar = tqdm(total=n_entries, desc=f'library {task}', disable=not progress)
    for g in goals:
        s = GoalSearch(g, spec, model, time.perf_counter() + cma_time_s, clearance_mm)
        best = s.cma(int(rng.integers(1 << 30)))
        if best is not None:
            n = keep(best[0][None], best[1][None])
            bar.update(n)
    count = sum(len(x) for x in S_all)
    sig_s, sig_d = 0.15, 8.0
    while count < n_entries:
        S0 = np.concatenate(S_all)
        D0 = np.concatenate(D_all)
        if len(S0) == 0:
            break
        T0 = np.concatenate(tip_all)
        _, pick = cKDTree(T0).query(spec.goal_region.sample(rng, 64))
        S = np.clip(S0[pick] + sig_s * rng.standard_normal((64, nS)), p.s_min, p.s_max)
        D = np.clip(D0[pick] + sig_d * rng.standard_normal((64, 3)), 0.0, p.d_max)
        n = keep(S, D)
        count += n
        bar.update(n)
    bar.close()
    S = np.concatenate(S_all)
    D = np.concatenate(D_all)
    tip = np.concatenate(tip_all)
    taken = _thin(tip, min_spacing_mm)
    return DesignLibrary(stiffness=S[taken], displacement=D[taken], tip=tip[taken], task=task)


def main(argv: list[str] | None = None) -> int:
    """``python -m origami_ros.design.library --task T [--seed] [--entries] [--out]``."""
    ap = argparse.ArgumentParser(description='Build a planner warm-start library.')
    ap.add_argument('--task', required=True)
    ap.add_argument('--n-modules', type=int, default=5)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--seed-goals', type=int, default=24)
    ap.add_argument('--entries', type=int, default=4000)
    ap.add_argument('--force-margin', type=float, default=0.0,
                    help='robust library: motors this fraction weaker (e.g. 0.2)')
    ap.add_argument('--clearance', type=float, default=0.0,
                    help='robust library: paths this far beyond the collision clearance, mm')
    ap.add_argument('--out', default=None, help='default: the shipped location')
    a = ap.parse_args(argv)
    t0 = time.time()
    lib = build_library(a.task, a.n_modules, a.seed, a.seed_goals, a.entries,
                        force_margin=a.force_margin, clearance_mm=a.clearance)
    robust = a.force_margin > 0.0 or a.clearance > 0.0
    out = Path(a.out) if a.out else library_path(a.task, a.n_modules, robust)
    lib.save(out)
    print(f'{out}: {len(lib)} entries in {time.time() - t0:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
