"""Model parameters (docs/spec/model.md), loaded from ``config/model.yaml``."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

from origami_ros.locate import load_config


@dataclass(frozen=True)
class SolverOptions:
    """Numerics of the equilibrium solver (see :mod:`origami_ros.model.solver`)."""

    substep_mm: float = 5.0   # largest tendon change per internal continuation increment
    max_iter: int = 60        # Newton iterations per increment before giving up
    tol_kkt: float = 1e-9     # stationarity / multiplier-sign tolerance (model units per mm)
    tol_feas: float = 1e-8    # tendon-constraint tolerance (mm)


@dataclass(frozen=True)
class ModelParams:
    """Geometry, stiffness and actuation parameters. Lengths mm, angles rad."""

    r: float = 17.8979
    h: float = 32.0
    phi: float = math.radians(10.0)
    b_min: float = 4.0
    plate_thickness: float = 1.5
    protrusion: float = 2.0
    outline_margin: float = 3.0
    kappa: float = 0.5
    s_min: float = 0.4
    s_max: float = 2.5
    force_limit: float = 0.15
    d_max: float = 170.0
    clearance: float = 1.0
    solver: SolverOptions = field(default_factory=SolverOptions)

    # derived quantities ------------------------------------------------------
    @property
    def l(self) -> float:  # noqa: E743 - the spec's symbol
        """Side of the joint triangle, ``2 r sin 60°``."""
        return 2.0 * self.r * math.sin(math.radians(60.0))

    @property
    def a(self) -> float:
        """Vertical link length (rigid)."""
        return math.sqrt(2 * self.r**2 * (1 - math.cos(self.phi)) + self.h**2)

    @property
    def b_ini(self) -> float:
        """Straight length of a diagonal link."""
        return math.sqrt(2 * self.r**2 * (1 - math.cos(2 * math.pi / 3 - self.phi)) + self.h**2)

    @property
    def base_offset(self) -> float:
        """World frame to module 1's bottom joint frame (plate + protrusion)."""
        return self.plate_thickness + self.protrusion

    @property
    def stack_offset(self) -> float:
        """Module j top joint frame to module j+1 bottom joint frame."""
        return 2 * self.protrusion + self.plate_thickness

    @property
    def tip_offset(self) -> float:
        """Last top joint frame to the tip (centre of the top face of the last plate)."""
        return self.protrusion + self.plate_thickness

    @classmethod
    def from_config(cls, **overrides: Any) -> ModelParams:
        """Parameters from ``config/model.yaml``, then keyword overrides."""
        cfg = dict(load_config('model'))
        solver = SolverOptions(**cfg.pop('solver', {}))
        if 'phi_deg' in cfg:
            cfg['phi'] = math.radians(cfg.pop('phi_deg'))
        names = {f.name for f in fields(cls)}
        unknown = set(cfg) - names
        if unknown:
            raise ValueError(f'config/model.yaml: unknown keys {sorted(unknown)}')
        p = cls(solver=solver, **cfg)
        if overrides:
            sov = overrides.pop('solver', None)
            if isinstance(sov, dict):
                overrides['solver'] = replace(p.solver, **sov)
            elif sov is not None:
                overrides['solver'] = sov
            bad = set(overrides) - names
            if bad:
                raise ValueError(f'unknown model parameters {sorted(bad)}')
            p = replace(p, **overrides)
        return p
