"""Domain randomisation: the simulated arm differs from the design the policy is told.

A deployed arm never has exactly its design's stiffness: the stiffness scheduler declares
``/stiffness_ready`` once every VSJ is within its ``tolerance`` of the target, the thermal curve
is a fit, and the model's force limit and joint stiffness are estimates. Per episode and per arm,
:class:`Randomisation` draws

- the true stiffness ``S_true = S * (1 + U(-rel, rel)) + U(-abs, abs)`` per VSJ,
- the force limit ``F_l * (1 + U(-fl, fl))`` and the spherical-joint stiffness
  ``kappa * (1 + U(-k, k))`` per arm,
- a tendon zero offset ``U(-off, off)`` mm per tendon (the motor pulls ``D + offset``, kept in
  ``[0, d_max]``).

The physics (solve, collision, distance) runs on the drawn arm; the observation keeps the nominal
design and the commanded displacements, beside the measured shape and tip (what a real controller
knows). Draws come from a ``numpy`` generator seeded once per core, so runs are reproducible.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:   # (imported lazily below: keeps this module light)
    from origami_ros.model import ForwardModel

# Range the drawn true stiffness is kept in (model units): positive, and wide enough that
# +-20 % plus 0.05 around [0.4, 2.5] is never clipped.
TRUE_STIFFNESS_RANGE = (0.05, 5.0)


def perturbed_arm_model(model: ForwardModel) -> ForwardModel:
    """``model`` with its stiffness range widened to :data:`TRUE_STIFFNESS_RANGE`.

    The physics of an arm whose true stiffness left the design range (a drawn error, a
    predictor's scaled design); everything else is ``model``'s.
    """
    from origami_ros.model import ForwardModel  # noqa: PLC0415 - keeps this module light

    lo, hi = TRUE_STIFFNESS_RANGE
    return ForwardModel(n_modules=model.n, params=replace(model.params, s_min=lo, s_max=hi))


@dataclass(frozen=True)
class Randomisation:
    """Sizes of the per-episode model errors (all uniform, symmetric, half-widths).

    Attributes:
        stiffness_abs: absolute stiffness error (model units).
        stiffness_rel: relative stiffness error (fraction).
        force_limit_rel: relative force-limit error (fraction).
        kappa_rel: relative spherical-joint stiffness error (fraction).
        tendon_offset_mm: tendon zero offset (mm).
    """

    stiffness_abs: float = 0.0
    stiffness_rel: float = 0.0
    force_limit_rel: float = 0.0
    kappa_rel: float = 0.0
    tendon_offset_mm: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not np.isfinite(v) or v < 0.0:
                raise ValueError(f'randomisation {f.name} must be finite and >= 0, got {v!r}')
        if self.stiffness_rel >= 1.0 or self.force_limit_rel >= 1.0 or self.kappa_rel >= 1.0:
            raise ValueError('relative randomisation errors must be below 1 (100 %)')

    @classmethod
    def from_config(cls, cfg: dict | None) -> Randomisation | None:
        """From ``config/training.yaml``'s ``randomisation`` block; None when off or absent.

        Args:
            cfg: the block (``enabled`` plus the attribute names), or None.

        Returns:
            The randomisation, or None when ``enabled`` is false or every size is zero.

        Raises:
            ValueError: an unknown key or a bad size.
        """
        if not cfg or not cfg.get('enabled', True):
            return None
        names = {f.name for f in fields(cls)}
        unknown = set(cfg) - names - {'enabled'}
        if unknown:
            raise ValueError(f'randomisation: unknown keys {sorted(unknown)}; '
                             f'known: {sorted(names)}')
        r = cls(**{k: float(v) for k, v in cfg.items() if k in names})
        return r if r.active else None

    @property
    def active(self) -> bool:
        """Whether any error is drawn at all."""
        return any(getattr(self, f.name) > 0.0 for f in fields(self))

    def as_dict(self) -> dict:
        """Plain dict (for config.yaml / results)."""
        return asdict(self)

    def sample(self, rng: np.random.Generator, stiffness: np.ndarray, force_limit: float,
               kappa: float) -> dict:
        """Draw the true arm for ``B`` episodes.

        Args:
            rng: the generator to draw from.
            stiffness: nominal designs (B, 3N).
            force_limit: nominal force limit (model units per mm).
            kappa: nominal spherical-joint stiffness.

        Returns:
            ``stiffness`` (B, 3N), ``force_limit`` (B,), ``kappa`` (B,),
            ``tendon_offset`` (B, 3) mm.
        """
        S = np.asarray(stiffness, dtype=np.float64)
        B = S.shape[0]
        rel = rng.uniform(-self.stiffness_rel, self.stiffness_rel, S.shape)
        ab = rng.uniform(-self.stiffness_abs, self.stiffness_abs, S.shape)
        true = np.clip(S * (1.0 + rel) + ab, *TRUE_STIFFNESS_RANGE)
        fl = force_limit * (1.0 + rng.uniform(-self.force_limit_rel, self.force_limit_rel, B))
        kp = kappa * (1.0 + rng.uniform(-self.kappa_rel, self.kappa_rel, B))
        off = rng.uniform(-self.tendon_offset_mm, self.tendon_offset_mm, (B, 3))
        return {'stiffness': true, 'force_limit': fl, 'kappa': kp, 'tendon_offset': off}
