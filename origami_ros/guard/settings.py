"""Settings of the command guard and its decision codes (no rclpy).

:class:`ShieldSettings` (the safety shield, :mod:`origami_ros.guard.shield`) and
:class:`CorrectorSettings` (the terminal precision corrector, :mod:`origami_ros.guard.corrector`),
read from ``config/safety_shield.yaml`` by :func:`load_guard_settings`; the per-arm decisions of
:class:`origami_ros.guard.command_guard.CommandGuard` (``last['mode']``).
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from origami_ros.locate import config_defaults, load_config

__all__ = ['ShieldSettings', 'CorrectorSettings', 'load_guard_settings', 'JACOBIAN_AT',
           'POLICY', 'CORRECTOR', 'SHRUNK', 'HELD', 'UNTRUSTED', 'MODE_NAMES']

# where the corrector's Jacobian is evaluated (CorrectorSettings.jacobian)
JACOBIAN_AT = ('measured', 'nominal')

# guard decisions per arm (``CommandGuard.last['mode']``)
POLICY, CORRECTOR, SHRUNK, HELD, UNTRUSTED = 0, 1, 2, 3, 4
MODE_NAMES = ('policy', 'corrector', 'shrunk', 'held', 'untrusted')


@dataclass(frozen=True)
@config_defaults('safety_shield', 'shield')
class ShieldSettings:
    """Settings of the safety shield (module docstring).

    Attributes:
        enabled: check commands at all.
        margin_mm: extra clearance the predicted arm must keep beyond the collision clearance
            (1 mm), mm.
        scales: fractions of the (masked) proposed step tried, largest first.
        fk_tolerance_mm: largest tolerated difference between the forward kinematics of the
            measured chords and the measured tip, mm; beyond it the command is held.
        approach_factor: a predicted approach to an obstacle (the drop of the smallest
            distance) is counted ``1 + approach_factor`` times, for the real arm's larger
            motion under stiffness error.
        ensemble_rel: besides the nominal design, predict with the design scaled by
            ``1 -+ ensemble_rel`` (a softer and a stiffer arm, each followed along the same
            commands) and keep the smallest predicted distance; 0: the nominal model only.
    """

    enabled: bool
    margin_mm: float
    scales: tuple[float, ...]
    fk_tolerance_mm: float
    approach_factor: float
    ensemble_rel: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.margin_mm) and self.margin_mm >= 0.0):
            raise ValueError(f'shield margin_mm must be finite and >= 0, got {self.margin_mm!r}')
        sc = tuple(float(s) for s in self.scales)
        if not sc or any(not (0.0 < s <= 1.0) for s in sc):
            raise ValueError(f'shield scales must be fractions in (0, 1], got {self.scales!r}')
        object.__setattr__(self, 'scales', tuple(sorted(sc, reverse=True)))
        if not (np.isfinite(self.approach_factor) and self.approach_factor >= 0.0):
            raise ValueError(f'shield approach_factor must be >= 0, got {self.approach_factor!r}')
        if not (np.isfinite(self.ensemble_rel) and 0.0 <= self.ensemble_rel < 0.9):
            raise ValueError(f'shield ensemble_rel must be in [0, 0.9), got {self.ensemble_rel!r}')
        if not (np.isfinite(self.fk_tolerance_mm) and self.fk_tolerance_mm > 0.0):
            raise ValueError(f'shield fk_tolerance_mm must be > 0, got {self.fk_tolerance_mm!r}')


@dataclass(frozen=True)
@config_defaults('safety_shield', 'corrector')
class CorrectorSettings:
    """Settings of the terminal precision corrector (module docstring).

    Attributes:
        enabled: correct at all.
        radius_mm: the corrector takes over when the measured tip is this close to the goal, mm.
        gain: fraction of the damped-least-squares step taken (0, 1].
        damping: ``lambda`` of the damped least squares (mm/mm, as ``J``).
        deadband_mm: hold when the measured tip is this close to the goal, mm.
        jacobian: where ``J`` is evaluated: ``'measured'`` (default) at the measured chords,
            with the tendon modes read from them (:func:`measured_equilibrium`), or
            ``'nominal'`` at the nominal model's equilibrium of the current command (the
            first corrector; an ablation).
        tendon_tolerance_mm: with ``jacobian: measured``, a tendon whose measured face
            shortening falls short of its command by more than this counts as stalled, one
            whose shortening exceeds it by more as slack, else taut, mm. Above the tendon zero
            offsets a real arm has (the training randomisation draws up to 0.5 mm).
        release_factor: once engaged, the corrector keeps the arm until the measured tip is
            ``release_factor * radius_mm`` from the goal (hysteresis: a corrector step that
            overshoots past ``radius_mm`` is not handed back to the policy, whose step would
            bring it back in, a cycle seen on 1 of 32 held-out goals).
        trust_region: judge every corrector step by the *measured* error it gave: a step that
            did not reduce it is undone (the command goes back to the best one measured in
            this approach) and the largest tendon step halves; one that did doubles it again,
            up to the step limit. The damped least squares on a Jacobian that is right only to
            first order can overshoot where the arm's response bends (tendons going slack,
            chords reaching a bound); this makes the approach monotone in the measured error.
            False: every step is the full damped-least-squares step (the older corrector).
        min_step_mm: with ``trust_region``, once the step bound falls below this the corrector
            holds the best command (a local minimum of the measured error), mm.
    """

    enabled: bool
    radius_mm: float
    gain: float
    damping: float
    deadband_mm: float
    jacobian: str
    tendon_tolerance_mm: float
    release_factor: float
    trust_region: bool
    min_step_mm: float
    stall_ratio: float
    idle_steps: int
    idle_step_mm: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.release_factor) and self.release_factor >= 1.0):
            raise ValueError(f'corrector release_factor must be >= 1, got '
                             f'{self.release_factor!r}')
        if int(self.idle_steps) != self.idle_steps or self.idle_steps < 1:
            raise ValueError(f'corrector idle_steps must be a whole number >= 1, got '
                             f'{self.idle_steps!r}')
        if not (np.isfinite(self.idle_step_mm) and self.idle_step_mm >= 0.0):
            raise ValueError(f'corrector idle_step_mm must be >= 0, got {self.idle_step_mm!r}')
        if not (np.isfinite(self.stall_ratio) and 0.0 < self.stall_ratio <= 1.0):
            raise ValueError(f'corrector stall_ratio must be in (0, 1], got '
                             f'{self.stall_ratio!r}')
        if not (np.isfinite(self.min_step_mm) and self.min_step_mm > 0.0):
            raise ValueError(f'corrector min_step_mm must be > 0, got {self.min_step_mm!r}')
        if self.jacobian not in JACOBIAN_AT:
            raise ValueError(f'corrector jacobian must be one of {JACOBIAN_AT}, got '
                             f'{self.jacobian!r}')
        if not (np.isfinite(self.tendon_tolerance_mm) and self.tendon_tolerance_mm > 0.0):
            raise ValueError(f'corrector tendon_tolerance_mm must be > 0, got '
                             f'{self.tendon_tolerance_mm!r}')
        if not (np.isfinite(self.radius_mm) and self.radius_mm > 0.0):
            raise ValueError(f'corrector radius_mm must be > 0, got {self.radius_mm!r}')
        if not (0.0 < self.gain <= 1.0):
            raise ValueError(f'corrector gain must be in (0, 1], got {self.gain!r}')
        if not (np.isfinite(self.damping) and self.damping >= 0.0):
            raise ValueError(f'corrector damping must be finite and >= 0, got {self.damping!r}')
        if not (np.isfinite(self.deadband_mm) and 0.0 <= self.deadband_mm < self.radius_mm):
            raise ValueError(f'corrector deadband_mm must be in [0, radius_mm), got '
                             f'{self.deadband_mm!r}')


def _settings(cls: type, cfg: dict | None, what: str):
    """``cls`` from a config mapping (unknown keys refused); None when disabled."""
    cfg = dict(cfg or {})
    names = {f.name for f in fields(cls)}
    unknown = set(cfg) - names
    if unknown:
        raise ValueError(f'{what}: unknown keys {sorted(unknown)}; known: {sorted(names)}')
    if 'scales' in cfg:
        cfg['scales'] = tuple(cfg['scales'])
    s = cls(**cfg)
    return s if s.enabled else None


def load_guard_settings(overrides: dict | None = None
                        ) -> tuple[ShieldSettings | None, CorrectorSettings | None]:
    """The shield and corrector settings of ``config/safety_shield.yaml`` (None: disabled).

    Args:
        overrides: ``{'shield': {...}, 'corrector': {...}}`` applied over the file.

    Returns:
        ``(shield, corrector)``, each None when its ``enabled`` is false.

    Raises:
        ValueError: an unknown key or a bad value.
    """
    cfg = load_config('safety_shield')
    over = overrides or {}
    bad = set(over) - {'shield', 'corrector'}
    if bad:
        raise ValueError(f'guard overrides: unknown sections {sorted(bad)}')
    sh = {**(cfg.get('shield') or {}), **(over.get('shield') or {})}
    co = {**(cfg.get('corrector') or {}), **(over.get('corrector') or {})}
    return (_settings(ShieldSettings, sh, 'safety_shield.yaml shield'),
            _settings(CorrectorSettings, co, 'safety_shield.yaml corrector'))
