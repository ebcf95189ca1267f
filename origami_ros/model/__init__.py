"""Forward model of the origami manipulator (docs/spec/model.md). No rclpy here.

``ModelParams`` / ``SolverOptions`` (:mod:`.params`, plain Python) and ``ForwardModel`` /
``Equilibrium`` (:mod:`.forward`, numba) are imported on first use (PEP 562), so a node that
only reads the model's parameters does not load numba.
"""
from __future__ import annotations

import importlib

_NAMES = {'ForwardModel': 'forward', 'Equilibrium': 'forward', 'ModelParams': 'params',
          'SolverOptions': 'params'}

__all__ = ['ForwardModel', 'Equilibrium', 'ModelParams', 'SolverOptions']


def __getattr__(name: str):
    mod = _NAMES.get(name)
    if mod is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(f'{__name__}.{mod}'), name)
    globals()[name] = value
    return value
