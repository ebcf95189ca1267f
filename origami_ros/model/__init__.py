"""Forward model of the origami manipulator (docs/spec/model.md). No rclpy here.

``ModelParams`` / ``SolverOptions`` (:mod:`.params`, plain Python) and ``ForwardModel`` /
``Equilibrium`` (:mod:`.forward`, numba) are imported on first use (PEP 562), so a node that
only reads the model's parameters does not load numba.
"""
from __future__ import annotations

import os

from origami_ros.lazy import lazy_exports

# numba's parallel batch loops (solver, poses) run on its OpenMP layer, whose idle workers
# spin-wait by default: on a shared, oversubscribed machine they burned as much CPU as the
# solves (benchmarks/bench_model.py, 2 threads: ~10,000 vs ~23,500 equilibria per CPU s, wall
# x1.3-2.0 with passive waiting; docs/performance.md). The setting is read when numba starts
# its threads (the first parallel call, after this import); a value set by the user is kept.
os.environ.setdefault('OMP_WAIT_POLICY', 'PASSIVE')

_NAMES = {'ForwardModel': 'forward', 'Equilibrium': 'forward', 'ModelParams': 'params',
          'SolverOptions': 'params'}

__all__ = ['ForwardModel', 'Equilibrium', 'ModelParams', 'SolverOptions']


__getattr__, __dir__ = lazy_exports(__name__, _NAMES, globals())
