"""Speed of the collision check the planner and training call in their hot loops.

    python benchmarks/bench_collision.py [--old FILE]

Times ``in_collision`` and ``min_clearance`` on batches of 64 and 1024 random arms against
``one_obstacle``'s walls (rectangles, and the same walls as a scene of boxes) and against a
generated three-box scene with turned boxes. ``--old FILE``: also time another copy of
``envs/collision.py`` (e.g. ``git show main:origami_ros/envs/collision.py > /tmp/old.py``) on
the rectangles, for a before/after comparison on the same machine.
"""
import argparse
import importlib.util
import sys
import time
from collections.abc import Callable

import numpy as np

from origami_ros.envs import collision
from origami_ros.envs.scene import generate_scene, task_scene
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel


def best_of(fn: Callable[[], object], n: int = 7) -> float:
    """The shortest of ``n`` timed calls of ``fn``, s."""
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return min(t)


def main() -> None:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser()
    ap.add_argument('--old', default=None)
    a = ap.parse_args()
    model = ForwardModel(n_modules=5)
    rng = np.random.default_rng(0)
    rects = np.array([r.as_array() for r in load_task('one_obstacle').obstacles])
    walls = task_scene('one_obstacle')
    three, _ = generate_scene(5, 0, n_boxes=3)
    mods = [('new', collision)]
    if a.old:
        spec = importlib.util.spec_from_file_location('old_collision', a.old)
        old = importlib.util.module_from_spec(spec)
        sys.modules['old_collision'] = old
        spec.loader.exec_module(old)
        mods.append(('old', old))
    for B in (64, 1024):
        S = rng.uniform(0.4, 2.5, (B, model.n_stiffness))
        D = np.column_stack([rng.uniform(40, 170, B), rng.uniform(0, 60, (B, 2))])
        poses = model.solve_batch(D, S).plate_poses
        for name, m in mods:
            cases = [('rectangles', rects)]
            if name == 'new':
                cases += [('walls as boxes', walls), ('3 turned boxes', three)]
            for label, obs in cases:
                ti = best_of(lambda m=m, obs=obs, poses=poses: m.in_collision(poses, obs))
                tm = best_of(lambda m=m, obs=obs, poses=poses: m.min_clearance(poses, obs))
                print(f'{name:3s} B={B:5d} {label:15s} in_collision {ti * 1e3:7.2f} ms  '
                      f'min_clearance {tm * 1e3:7.2f} ms')


if __name__ == '__main__':
    main()
