"""Co-optimisation of stiffness and policy (Schaff et al. 2019) and PPO glue.

``DesignDistribution`` (torch) is imported on first use (PEP 562), so the torch-free modules of
this package (``checkpoint``, ``numpy_policy``) load without torch.
"""
from __future__ import annotations

__all__ = ['DesignDistribution']


def __getattr__(name: str):
    if name == 'DesignDistribution':
        from .distribution import DesignDistribution  # noqa: PLC0415
        globals()[name] = DesignDistribution
        return DesignDistribution
    raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
