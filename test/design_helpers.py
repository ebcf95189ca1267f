"""Test helpers for the design tests.

An independent replay of a planned tendon path, and the commands-only least squares that the
independent reachability checks use.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from origami_ros.envs.collision import min_clearance


def replay(fm, S, path, obstacles):
    """Independent replay: one solve per row from the previous row, collision at every row.

    Returns:
        ``(final equilibrium, smallest clearance over the rows)``.
    """
    eq = None
    margin = np.inf
    for d in path:
        eq = fm.solve(d, S, start=eq)
        assert eq.converged
        if obstacles:
            margin = min(margin, float(min_clearance(eq.plate_poses[None], obstacles)[0]))
    return eq, margin


def reachable_by_commands(model, S, goal, d0, return_command: bool = False, **lsq):
    """Closest approach to ``goal`` over the tendon commands alone, design ``S`` fixed (mm).

    Generic bounded least squares over ``[0, 170]^3`` (scipy, finite differences); every
    evaluation solves the arm from the straight arm along the straight path to the command.
    ``lsq`` overrides the ``least_squares`` options (default ``diff_step=1e-3``, ``xtol`` and
    ``ftol`` 1e-10, ``max_nfev=80``). With ``return_command`` also the command it ends at.
    """
    def res(d):
        return model.solve(d, S).tip_position - goal
    opts = {'diff_step': 1e-3, 'xtol': 1e-10, 'ftol': 1e-10, 'max_nfev': 80, **lsq}
    r = least_squares(res, np.clip(d0, 0.0, 170.0), bounds=(0.0, 170.0), **opts)
    if return_command:
        return float(np.linalg.norm(r.fun)), r.x
    return float(np.linalg.norm(r.fun))
