"""Co-optimisation of stiffness and policy (Schaff et al. 2019) and PPO glue."""
from .distribution import DesignDistribution

__all__ = ['DesignDistribution']
