"""Compile (or load from numba's cache) the model's kernels, with progress: ``make install``.

    python -m origami_ros.model.warmup          # prints what it does and how long it took

The model's numba kernels (``cache=True``) compile on first use, which takes one to two minutes
on a busy 2-core machine and would otherwise happen silently inside the first node or command
that solves the model (``make demo`` looked as if heating took two minutes). Compiled code is
cached next to the package's modules, so after this every process that imports the same
installation starts in about a second. :func:`warm` is also what ``origami-bringup`` calls before
it starts its heating clock, so it reports compile time and heating time apart.
"""
from __future__ import annotations

import sys
import time
from collections.abc import Callable

import numpy as np

__all__ = ['warm']


def warm(n_modules: int = 5, log: Callable[[str], object] | None = None) -> float:
    """Run one single and one batched solve so that every kernel they use is compiled or loaded.

    Args:
        n_modules: the arm's number of modules.
        log: ``log(text)`` for progress (default: nothing).

    Returns:
        Seconds it took (compiling or loading the cache, then the solves).
    """
    t0 = time.monotonic()
    from origami_ros.model import ForwardModel  # noqa: PLC0415 - lazy: the numba import is the wait
    if log:
        log(f'model kernels: compiling or loading numba\'s cache for {n_modules} modules '
            f'(the first time on a machine takes a minute or two) ...')
    fm = ForwardModel(n_modules=n_modules)
    S = np.full(3 * n_modules, 1.0)
    eq = fm.solve(np.array([5.0, 0.0, 0.0]), S)
    fm.solve(np.array([10.0, 2.0, 0.0]), S, start=eq)
    fm.solve_batch(np.array([[5.0, 0.0, 0.0], [0.0, 5.0, 0.0]]), np.stack([S, S]))
    e2 = fm.solve_batch(np.zeros((2, 3)), np.stack([S, S]))
    # the planner's tendon paths: every row in one kernel call (ForwardModel.follow_rows)
    paths = np.array([[[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]], [[0.0, 0.0, 0.0], [0.0, 5.0, 0.0]]])
    fm.follow_rows(paths, np.stack([S, S]), np.ones((2, 2), dtype=bool), e2, plates=[])
    # the command guard's and the planner's implicit Jacobian (origami_ros/guard/)
    from origami_ros.model.sensitivity import tip_jacobian  # noqa: PLC0415 - lazy, as above
    tip_jacobian(fm, eq)
    # the box collision kernel (origami_ros/envs/collision.py; scenes)
    from origami_ros.envs.collision import Box, min_distance  # noqa: PLC0415 - lazy, as above
    min_distance(eq.plate_poses, [Box((0.0, 0.0, 50.0), (1.0, 1.0, 1.0), 10.0)])
    # the training step's batched collision kernel (origami_ros/envs/arm_kernels.py; its
    # segments: origami_ros/envs/segment_kernels.py, which the planner's clearance shares)
    from origami_ros.envs.arm_kernels import arm_collisions  # noqa: PLC0415 - lazy, as above
    arm_collisions(eq.plate_poses[None], [Box((0.0, 0.0, 50.0), (1.0, 1.0, 1.0), 10.0)],
                   [1.0, 3.0])
    # the planner's path clearance kernel (origami_ros/envs/clearance_kernels.py)
    from origami_ros.envs.clearance_kernels import arm_min_distance  # noqa: PLC0415 - lazy, as above
    arm_min_distance(eq.plate_poses, [Box((0.0, 0.0, 50.0), (1.0, 1.0, 1.0), 10.0)])
    dt = time.monotonic() - t0
    if log:
        log(f'model kernels: ready in {dt:.1f} s')
    return dt


def main() -> int:
    """Console entry: warm the kernels of the installed package, printing progress."""
    warm(log=lambda s: print(f'[warmup] {s}', file=sys.stderr, flush=True))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
