"""Gaussian design distribution over the 3N stiffnesses and its score-function update.

The design lives in a normalised coordinate ``z`` that maps ``[s_min, s_max]`` to ``[-1, 1]``.
``p_phi(z) = prod_i N(z_i; mu_i, sigma_i)`` with learnable ``mu`` and ``log sigma``.
Samples are clipped to ``[-1, 1]`` before they reach the simulator; the log-probability uses
the unclipped sample. One update is one Adam step on ``-mean_i[log p(z_i) * R_norm_i]``,
``R_norm`` the designs' mean episode returns standardised across the batch (tasks.md).
"""
from __future__ import annotations

import math

import numpy as np
import torch


class DesignDistribution:
    """Independent Gaussians over ``dim`` normalised stiffnesses.

    Args:
        dim: number of stiffnesses (3N).
        s_min, s_max: physical stiffness range.
        mean0: initial means (normalised; default 0, the centre of the range).
        std0: initial standard deviations (normalised; default 0.577, that of a uniform).
        lr: Adam learning rate (default 1e-3).
    """

    def __init__(self, dim: int, s_min: float = 0.4, s_max: float = 2.5, mean0: float = 0.0,
                 std0: float = 0.577, lr: float = 1e-3, seed: int = 0):
        self.dim = int(dim)
        self.s_min = float(s_min)
        self.s_max = float(s_max)
        self.mean = torch.full((dim,), float(mean0), dtype=torch.float64, requires_grad=True)
        self.log_std = torch.full((dim,), math.log(std0), dtype=torch.float64, requires_grad=True)
        self.opt = torch.optim.Adam([self.mean, self.log_std], lr=lr)
        self.rng = np.random.default_rng(seed)

    # coordinates ---------------------------------------------------------------
    def to_stiffness(self, z: np.ndarray) -> np.ndarray:
        """Normalised (any shape) -> physical stiffness, clipped to the range."""
        z = np.clip(np.asarray(z, dtype=np.float64), -1.0, 1.0)
        return self.s_min + 0.5 * (z + 1.0) * (self.s_max - self.s_min)

    def to_normalised(self, s: np.ndarray) -> np.ndarray:
        """Physical stiffness (any shape) -> normalised coordinate (not clipped)."""
        s = np.asarray(s, dtype=np.float64)
        return 2.0 * (s - self.s_min) / (self.s_max - self.s_min) - 1.0

    # sampling and update ---------------------------------------------------------
    def sample(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` designs: (z unclipped (n, dim), stiffness (n, dim))."""
        mu = self.mean.detach().numpy()
        sd = np.exp(self.log_std.detach().numpy())
        z = mu + sd * self.rng.standard_normal((n, self.dim))
        return z, self.to_stiffness(z)

    def log_prob(self, z: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Log-density of designs ``z`` (n, dim) (unclipped, normalised): tensor (n,)."""
        z = torch.as_tensor(np.asarray(z), dtype=torch.float64)
        var = torch.exp(2 * self.log_std)
        lp = -0.5 * (z - self.mean) ** 2 / var - self.log_std - 0.5 * math.log(2 * math.pi)
        return lp.sum(-1)

    def update(self, z: np.ndarray, returns: np.ndarray) -> dict:
        """One score-function step from designs ``z`` (n, dim) and their mean returns (n,)."""
        R = np.asarray(returns, dtype=np.float64)
        if R.shape != (np.asarray(z).shape[0],):
            raise ValueError(f'returns must have shape ({np.asarray(z).shape[0]},), got {R.shape}')
        if not np.all(np.isfinite(R)):
            raise ValueError('returns contain NaN or infinity')
        sd = R.std()
        Rn = (R - R.mean()) / (sd if sd > 1e-12 else 1.0)
        loss = -(self.log_prob(z) * torch.as_tensor(Rn)).mean()
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()
        return {'loss': float(loss.detach()), 'return_mean': float(R.mean())}

    def mode(self) -> np.ndarray:
        """The final design: the means, clipped to the range, in physical units."""
        return self.to_stiffness(self.mean.detach().numpy())

    @property
    def std(self) -> np.ndarray:
        """Standard deviations (dim,), normalised units."""
        return np.exp(self.log_std.detach().numpy())

    @property
    def mean_np(self) -> np.ndarray:
        """Means (dim,), normalised units (a copy)."""
        return self.mean.detach().numpy().copy()

    # persistence ---------------------------------------------------------------
    def state_dict(self) -> dict:
        """Means, log stds, optimiser and generator state (for resuming)."""
        return {'mean': self.mean.detach().clone(), 'log_std': self.log_std.detach().clone(),
                'opt': self.opt.state_dict(), 'rng': self.rng.bit_generator.state,
                'dim': self.dim, 's_min': self.s_min, 's_max': self.s_max}

    def load_state_dict(self, st: dict) -> None:
        """Restore a :meth:`state_dict`."""
        with torch.no_grad():
            self.mean.copy_(st['mean'])
            self.log_std.copy_(st['log_std'])
        self.opt.load_state_dict(st['opt'])
        self.rng.bit_generator.state = st['rng']
