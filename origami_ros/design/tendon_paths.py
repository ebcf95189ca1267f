"""Quasi-static tendon paths: construction and collision-checked simulation (no rclpy).

A tendon path is a (K, 3) array of commanded displacements (mm) that starts at ``D = 0`` and
changes each tendon by at most ``step_mm`` (5 mm, the env's action limit) from one row to the
next, inside ``[0, d_max]``. The arm follows it quasi-statically: every row is solved warm-
started from the previous row's equilibrium (the branch the real arm follows), and the arm is
checked for collision at every row, not only at the end.
"""
from __future__ import annotations

import numpy as np

from origami_ros.envs.clearance_kernels import arm_min_distance
from origami_ros.model import Equilibrium, ForwardModel
from origami_ros.units import D_MAX_MM


def segment(d_from: np.ndarray, d_to: np.ndarray, step_mm: float = 5.0) -> np.ndarray:
    """Rows after ``d_from`` along the straight line to ``d_to``, each tendon step <= ``step_mm``.

    Args:
        d_from: (3,) start displacements, mm (not included in the output).
        d_to: (3,) end displacements, mm (the last row).
        step_mm: largest change of any tendon between rows, mm.

    Returns:
        (k, 3) rows, k = ceil(max |d_to - d_from| / step_mm) (0 rows when equal).
    """
    a = np.asarray(d_from, dtype=np.float64)
    b = np.asarray(d_to, dtype=np.float64)
    k = int(np.ceil(np.max(np.abs(b - a)) / step_mm - 1e-9))
    if k <= 0:
        return np.zeros((0, 3))
    t = np.arange(1, k + 1)[:, None] / k
    return a + t * (b - a)


def waypoint_path(waypoints: np.ndarray, step_mm: float = 5.0) -> np.ndarray:
    """Path from ``D = 0`` through ``waypoints`` (W, 3) mm in order: (K, 3), first row 0."""
    rows = [np.zeros((1, 3))]
    prev = np.zeros(3)
    for w in np.atleast_2d(np.asarray(waypoints, dtype=np.float64)):
        rows.append(segment(prev, w, step_mm))
        prev = w
    return np.concatenate(rows)


def check_path(path: np.ndarray, d_max: float = D_MAX_MM, step_mm: float = 5.0) -> None:
    """Raise ``ValueError`` unless ``path`` (K, 3) is a valid tendon path.

    Valid: finite, starts at 0, every step and every value within the limits.
    """
    p = np.asarray(path, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 1:
        raise ValueError(f'tendon path must have shape (K, 3), got {p.shape}')
    if not np.all(np.isfinite(p)):
        raise ValueError('tendon path contains NaN or infinity')
    if np.any(p[0] != 0.0):
        raise ValueError(f'tendon path must start at D = 0, starts at {p[0]}')
    if p.min() < 0.0 or p.max() > d_max:
        raise ValueError(f'tendon path leaves [0, {d_max:g}] mm')
    if p.shape[0] > 1 and np.abs(np.diff(p, axis=0)).max() > step_mm + 1e-9:
        raise ValueError(f'tendon path has a step larger than {step_mm:g} mm')


def simulate_paths(model: ForwardModel, S: np.ndarray, paths: list[np.ndarray],
                   obstacles: object = (), clearance: float | None = None
                   ) -> tuple[Equilibrium, np.ndarray, np.ndarray]:
    """Follow B tendon paths quasi-statically, batched, checking collision at every row.

    Args:
        model: the forward model.
        S: (B, 3N) stiffnesses.
        paths: (B, K, 3) tendon paths, mm (shorter paths padded by repeating their last row).
        obstacles: the task's obstacles (``Rectangle`` sequence).
        clearance: collision clearance, mm (default the model's, 1 mm).

    Returns:
        ``(final, min_clearance_mm, converged)``: the final equilibria (batch B), the smallest
        margin to collision over every row of each path ((B,), mm; ``inf`` without obstacles;
        negative means a collision somewhere on the path) and whether every solve converged
        ((B,) bool).

    Raises:
        ValueError: a path row outside ``[0, d_max]`` or not finite (the model's checks).
    """
    S = np.atleast_2d(np.asarray(S, dtype=np.float64))
    paths = np.asarray(paths, dtype=np.float64)
    B, K = paths.shape[:2]
    c = model.params.clearance if clearance is None else clearance
    _check_rows(model, paths)
    # a padded path's last rows repeat its end: only the rows that move are solved (the
    # equilibrium of a repeated command is the one already found) and collision-checked, and
    # the check of every row runs once over all rows together (one call instead of K)
    moving = np.ones((B, K), dtype=bool)
    moving[:, 1:] = np.any(paths[:, 1:] != paths[:, :-1], axis=2)
    eq = model.solve_batch(paths[:, 0], S)             # row 0 from the straight arm
    conv = eq.converged.copy()
    rows = [(np.arange(B), eq.plate_poses)] if obstacles else None
    if K > 1 and moving[:, 1:].any():
        eq, conv = model.follow_rows(paths, S, moving, eq, plates=rows)
    mc = np.full(B, np.inf)
    if obstacles:
        # collision.min_clearance's values, compiled (envs.clearance_kernels)
        mcs = arm_min_distance(np.concatenate([pl for _, pl in rows]), obstacles) - float(c)
        np.minimum.at(mc, np.concatenate([idx for idx, _ in rows]), mcs)
    return eq, mc, conv


def _check_rows(model: ForwardModel, paths: np.ndarray) -> None:
    """``ValueError`` unless every row of ``paths`` is a command the model takes (its message)."""
    if paths.ndim != 3 or paths.shape[-1] != 3:
        raise ValueError(f'paths must have shape (B, K, 3) (tendon displacements, mm), '
                         f'got {paths.shape}')
    d_max = model.params.d_max
    if not np.all(np.isfinite(paths)):
        raise ValueError(f'D contains NaN or infinity; allowed range is [0, {d_max:g}] mm')
    if paths.size and (paths.min() < 0.0 or paths.max() > d_max):
        raise ValueError(f'D must lie in [0, {d_max:g}] mm, got values in '
                         f'[{paths.min():g}, {paths.max():g}]')


def put_rows(eq: Equilibrium, idx: np.ndarray, sub: Equilibrium) -> None:
    """Write the batch ``sub`` into rows ``idx`` of the batch ``eq`` (in place)."""
    for name, value in vars(sub).items():
        getattr(eq, name)[idx] = value


def pad_paths(paths: list[np.ndarray]) -> np.ndarray:
    """Stack paths of different lengths (K_i, 3) into (B, max K, 3), repeating last rows."""
    K = max(len(p) for p in paths)
    out = np.empty((len(paths), K, 3))
    for i, p in enumerate(paths):
        out[i, :len(p)] = p
        out[i, len(p):] = p[-1]
    return out
