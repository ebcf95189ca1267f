"""Forward model of the origami manipulator (docs/spec/model.md). No rclpy here."""
from .forward import Equilibrium, ForwardModel
from .params import ModelParams, SolverOptions

__all__ = ['ForwardModel', 'Equilibrium', 'ModelParams', 'SolverOptions']
