"""Random arms: :class:`ArmFile` objects drawn around a base arm (tests, evaluation, training).

:class:`ArmSpread` holds the half-widths of uniform draws; :func:`draw_arm` draws one arm. The
default spread is issue 21's "well outside nominal": the thermoplastic curve's ``s_rigid`` and
``s_soft`` each +-20 % (and ``t_glass`` +-3 °C, ``tau`` +-20 %), every joint's
``stiffness_scale`` +-15 %, tendon offsets +-2 mm, force limit +-20 %, ``kappa`` +-30 %.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .arm_file import ArmFile, load_arm

__all__ = ['ArmSpread', 'draw_arm', 'WELL_OUTSIDE']


@dataclass(frozen=True)
class ArmSpread:
    """Half-widths of the uniform draws (relative unless named ``_mm`` / ``_c``)."""

    curve_rel: float = 0.20
    t_glass_c: float = 3.0
    tau_rel: float = 0.20
    joint_rel: float = 0.15
    offset_mm: float = 2.0
    force_limit_rel: float = 0.20
    kappa_rel: float = 0.30


WELL_OUTSIDE = ArmSpread()


def draw_arm(rng: np.random.Generator, base: ArmFile | None = None,
             spread: ArmSpread = WELL_OUTSIDE, name: str = 'drawn') -> ArmFile:
    """One arm drawn around ``base`` (default the nominal arm file)."""
    base = base or load_arm()
    m, th = base.nominal_model_params(), base.thermal_params()

    def rel(x: float, h: float) -> float:
        return float(x * (1.0 + rng.uniform(-h, h)))

    n3 = 3 * base.n_modules
    model = {**dict(base.model), 'kappa': rel(m.kappa, spread.kappa_rel),
             'force_limit': rel(m.force_limit, spread.force_limit_rel)}
    s_rigid = rel(th.s_rigid, spread.curve_rel)
    s_soft = rel(th.s_soft, spread.curve_rel)
    t_glass = float(th.t_glass + rng.uniform(-spread.t_glass_c, spread.t_glass_c))
    thermal = {**dict(base.thermal), 's_rigid': s_rigid, 's_soft': s_soft, 't_glass': t_glass,
               'tau': rel(th.tau, spread.tau_rel)}
    scale = np.asarray(base.stiffness_scale) * (1.0 + rng.uniform(-spread.joint_rel,
                                                                 spread.joint_rel, n3))
    off = np.asarray(base.tendon_offset_mm) + rng.uniform(-spread.offset_mm, spread.offset_mm, 3)
    return replace(base, name=name, model=model, thermal=thermal,
                   stiffness_scale=tuple(float(x) for x in scale),
                   tendon_offset_mm=tuple(float(x) for x in off))
