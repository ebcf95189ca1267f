#!/usr/bin/env python3
"""The training step's collision check with the shared bit-exact segment builder, against a ref's.

    NUMBA_NUM_THREADS=1 nice -n 10 python benchmarks/bench_segments_ab.py [--ref main]
        [--reps 10] [--calls 300] [--out out/bench_segments_ab.json]

``arm_kernels.arm_collisions`` of this checkout (segments by
``segment_kernels.arm_segments_exact``: numpy's ``R @ [cos, sin, 0]`` matmul, then one compiled
pass) and of ``--ref`` (``git show REF:origami_ros/envs/arm_kernels.py``, loaded beside the
package; before the unification its segments came from a compiled scalar builder) are called
on the training step's input: 64 solved arms (random designs and tendon displacements of
``one_obstacle``), its walls prepared once (``BoxSet``), clearances (1, 3) mm (the clearance
and the safety margin). Blocks of ``--calls`` calls in the order ABBA ABBA ..., process CPU
time per call. Also: how far each version's segments are from ``collision.arm_segments``
(elements that differ, largest difference) and whether the collisions of both equal
``collision.in_collision`` at each clearance; and the joint directions' matmul alone, stacked
(``R @ [cos, sin, 0]`` per plate, as ``arm_segments``) and as one matmul of the whole batch's
rows (``T.reshape(-1, 4)[:, :3] @ ...``, one BLAS call), best of 5 x 2000 calls, and whether
the two give the same bits here.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time
import timeit
from pathlib import Path

import numpy as np

from origami_ros.envs import arm_kernels as new_mod
from origami_ros.envs.collision import arm_segments, in_collision
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel

from _report import cpu_model, write_report

ROOT = Path(__file__).resolve().parents[1]


def load_ref(ref: str, tmp: str) -> object:
    """``origami_ros/envs/arm_kernels.py`` of git ref ``ref`` as a module of the package."""
    src = subprocess.run(['git', 'show', f'{ref}:origami_ros/envs/arm_kernels.py'], cwd=ROOT,
                         check=True, capture_output=True, text=True).stdout
    path = Path(tmp) / '_arm_kernels_ref.py'
    path.write_text(src)
    spec = importlib.util.spec_from_file_location('origami_ros.envs._arm_kernels_ref', path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def ref_segments(mod: object, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The segments the ref's ``arm_collisions`` checks (its own builder, whatever its name)."""
    for name in ('arm_segments_batch', 'arm_segments_exact'):
        if hasattr(mod, name):
            return getattr(mod, name)(T)
    raise AttributeError('the ref arm_kernels has no segment builder')


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--ref', default='main')
    ap.add_argument('--reps', type=int, default=10)
    ap.add_argument('--calls', type=int, default=300)
    ap.add_argument('--out', default='out/bench_segments_ab.json')
    args = ap.parse_args(argv)
    tmp = tempfile.mkdtemp(prefix='bench_segments_ab_')
    old_mod = load_ref(args.ref, tmp)
    task = load_task('one_obstacle')
    rng = np.random.default_rng(0)
    fm = ForwardModel(n_modules=5)
    eq = fm.solve_batch(rng.uniform(0.0, task.d_max_mm, (64, 3)), rng.uniform(0.4, 2.5, (64, 15)))
    T = np.ascontiguousarray(eq.plate_poses)
    clear = (1.0, 3.0)
    fns = {}
    hits = {}
    for name, mod in (('old', old_mod), ('new', new_mod)):
        box = mod.BoxSet(task.obstacles)
        fns[name] = (lambda f, b: (lambda: f(T, b, clear)))(mod.arm_collisions, box)
        hits[name] = fns[name]()
    ref_hits = np.stack([in_collision(T, task.obstacles, clearance=c) for c in clear], axis=-1)
    want = arm_segments(T)
    seg = {}
    for name, got in (('old', ref_segments(old_mod, T)),
                      ('new', new_mod.arm_segments_exact(T))):
        diff = np.concatenate([np.abs(g - w).ravel() for g, w in zip(got, want)])
        seg[name] = {'elements_differing': int(np.count_nonzero(diff)),
                     'elements': int(diff.size), 'max_abs_diff_mm': float(diff.max())}
    cpu = {'old': [], 'new': []}
    load0 = os.getloadavg()
    for rep in range(args.reps + 1):          # rep 0: warm-up, not recorded
        for name in ('old', 'new', 'new', 'old'):
            f = fns[name]
            c0 = time.process_time()
            for _ in range(args.calls):
                f()
            if rep:
                cpu[name].append((time.process_time() - c0) / args.calls * 1e6)
    med = {k: statistics.median(v) for k, v in cpu.items()}
    theta = 2.0 * np.pi * np.arange(3) / 3.0
    unit = np.stack([np.cos(theta), np.sin(theta), np.zeros(3)])
    rows = T.reshape(-1, 4)[:, :3]
    mm = {'stacked': lambda: T[..., :3, :3] @ unit, 'one_matmul': lambda: rows @ unit}
    mm_us = {k: min(timeit.repeat(f, number=2000, repeat=5)) / 2000 * 1e6 for k, f in mm.items()}
    one_equal = bool(np.array_equal(mm['stacked'](),
                                    mm['one_matmul']().reshape(T.shape[:2] + (4, 3))[:, :, :3]))
    res = {'ref': args.ref, 'arms': 64, 'task': 'one_obstacle', 'clearances': clear,
           'cpu_us_per_call': {k: [round(t, 2) for t in v] for k, v in cpu.items()},
           'median_us': med, 'new_over_old': med['new'] / med['old'],
           'segments_vs_arm_segments': seg,
           'hits_equal_in_collision': {k: bool(np.array_equal(h, ref_hits))
                                       for k, h in hits.items()},
           'matmul_us': mm_us, 'one_matmul_equal_stacked_here': one_equal,
           'collisions': int(ref_hits[:, 0].sum()), 'within_margin': int(ref_hits[:, 1].sum()),
           'reps': args.reps, 'calls_per_block': args.calls, 'order': 'ABBA',
           'cpu': cpu_model(), 'cores': os.cpu_count(),
           'numba_threads': os.environ.get('NUMBA_NUM_THREADS'),
           'load_avg_before': load0, 'load_avg': os.getloadavg()}
    print(f"arm_collisions, 64 arms, CPU us per call, median of {args.reps}: old ({args.ref}) "
          f"{med['old']:.1f}, new {med['new']:.1f}; new / old {res['new_over_old']:.3f}")
    for k, s in seg.items():
        print(f"{k}: segments differing from arm_segments {s['elements_differing']} of "
              f"{s['elements']} (max {s['max_abs_diff_mm']:.3g} mm); collisions equal "
              f"in_collision's: {res['hits_equal_in_collision'][k]}")
    print(f"joint directions' matmul alone, us: stacked {mm_us['stacked']:.1f}, one matmul "
          f"{mm_us['one_matmul']:.1f} (same bits here: {one_equal})")
    print(f"load {load0[0]:.2f} -> {res['load_avg'][0]:.2f}")
    write_report(res, args.out)
    return 0 if all(res['hits_equal_in_collision'].values()) else 1


if __name__ == '__main__':
    sys.exit(main())
