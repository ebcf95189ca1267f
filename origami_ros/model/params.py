"""Model parameters (docs/spec/model.md), loaded from ``config/model.yaml``."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any

from origami_ros.locate import load_config


@dataclass(frozen=True)
class SolverOptions:
    """Numerics of the equilibrium solver (see :mod:`origami_ros.model.solver`).

    ``config/model.yaml``'s ``solver`` section sets and documents each field.
    """

    substep_mm: float
    max_iter: int
    tol_kkt: float
    tol_feas: float


@dataclass(frozen=True)
class ModelParams:
    """Geometry, stiffness and actuation parameters. Lengths mm, angles rad.

    No defaults: ``config/model.yaml`` is the one place their values are written
    (:meth:`from_config`).
    """

    r: float
    h: float
    phi: float
    b_min: float
    plate_thickness: float
    protrusion: float
    outline_margin: float
    kappa: float
    s_min: float
    s_max: float
    force_limit: float
    d_max: float
    clearance: float
    solver: SolverOptions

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
        sv = cfg.pop('solver', None) or {}
        sv_names = {f.name for f in fields(SolverOptions)}
        if set(sv) != sv_names:
            raise ValueError(f'config/model.yaml: solver must set exactly {sorted(sv_names)}, '
                             f'got {sorted(sv)}')
        solver = SolverOptions(**sv)
        if 'phi_deg' in cfg:
            cfg['phi'] = math.radians(cfg.pop('phi_deg'))
        names = {f.name for f in fields(cls)}
        unknown = set(cfg) - names
        if unknown:
            raise ValueError(f'config/model.yaml: unknown keys {sorted(unknown)}')
        missing = sorted(names - set(cfg) - {'solver'})
        if missing:
            raise ValueError(f'config/model.yaml: missing keys {missing}')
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
