"""Test helpers for the design tests: an independent replay of a planned tendon path."""
from __future__ import annotations

import numpy as np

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
