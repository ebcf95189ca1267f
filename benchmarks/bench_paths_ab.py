"""``simulate_paths`` against its previous form, interleaved in one process (the hot path).

The previous form (kept here as the reference) solved every row of every padded path and ran
the collision check once per row; the shipped one solves only the rows that move and checks all
rows in one call. Both run on the same batches, alternately, ``--repeats`` times: the batch
shapes of the planner's stages on ``two_obstacles`` (16 library starts; 6 candidates x 8
scenario arms). Reports CPU ms per call (median), the ratio, and that the results agree.

    python benchmarks/bench_paths_ab.py --repeats 15 --out docs/bench_paths_ab.json
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from origami_ros.design import load_library
from origami_ros.design.tendon_paths import pad_paths, simulate_paths, waypoint_path
from origami_ros.envs.collision import min_clearance
from origami_ros.envs.tasks import load_task
from origami_ros.model import Equilibrium, ForwardModel

from _report import write_report


def simulate_paths_previous(model: ForwardModel, S: ArrayLike, paths: ArrayLike,
                            obstacles: Sequence = (), clearance: float | None = None
                            ) -> tuple[Equilibrium | None, np.ndarray, np.ndarray]:
    """The previous ``simulate_paths`` (every row solved, one collision call per row)."""
    S = np.atleast_2d(np.asarray(S, dtype=np.float64))
    paths = np.asarray(paths, dtype=np.float64)
    B, K = paths.shape[:2]
    c = model.params.clearance if clearance is None else clearance
    eq = None
    mc = np.full(B, np.inf)
    conv = np.ones(B, dtype=bool)
    for i in range(K):
        eq = model.solve_batch(paths[:, i], S, start=eq)
        conv &= eq.converged
        if obstacles:
            mc = np.minimum(mc, min_clearance(eq.plate_poses, obstacles, clearance=c))
    return eq, mc, conv


def main(argv: list[str] | None = None) -> int:
    """Time both forms on the same batches, alternately; write the JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--repeats', type=int, default=15)
    ap.add_argument('--out', default='out/bench_paths_ab.json')
    a = ap.parse_args(argv)
    model = ForwardModel(5)
    spec = load_task('two_obstacles')
    lib = load_library('two_obstacles', 5)
    rng = np.random.default_rng(0)
    batches = {}
    for name, n in (('library_starts_16', 16), ('scenario_arms_48', 48)):
        i = rng.integers(len(lib), size=n)
        paths = pad_paths([waypoint_path(d) for d in lib.displacement[i]])
        batches[name] = (lib.stiffness[i], paths)
    res = {'command': ' '.join(['python', 'benchmarks/bench_paths_ab.py',
                                *(argv if argv is not None else sys.argv[1:])]),
           'load_avg_start': os.getloadavg(), 'batches': {}}
    for name, (S, P) in batches.items():
        for f in (simulate_paths_previous, simulate_paths):     # warm-up, not timed
            f(model, S, P, spec.obstacles)
        t = {'previous': [], 'shipped': []}
        for _ in range(a.repeats):
            for key, f in (('previous', simulate_paths_previous), ('shipped', simulate_paths)):
                c0 = time.process_time()
                out = f(model, S, P, spec.obstacles)
                t[key].append(time.process_time() - c0)
                if key == 'previous':
                    ref = out
        eq, mc, conv = out
        agree = bool(np.array_equal(conv, ref[2]) and np.allclose(mc, ref[1], atol=1e-9)
                     and np.allclose(eq.tip_position, ref[0].tip_position, atol=1e-9))
        prev, new = np.median(t['previous']) * 1e3, np.median(t['shipped']) * 1e3
        res['batches'][name] = {'paths': int(P.shape[0]), 'rows': int(P.shape[1]),
                                'previous_cpu_ms_median': prev, 'shipped_cpu_ms_median': new,
                                'speed_up': prev / new, 'results_agree': agree}
        print(f'{name:20s} previous {prev:8.1f} ms  shipped {new:8.1f} ms  x{prev / new:.2f}  '
              f'results agree: {agree}')
    res['load_avg_end'] = os.getloadavg()
    write_report(res, a.out)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
