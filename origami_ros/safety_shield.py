"""Model-based command guard: a safety shield and a terminal precision corrector (no rclpy).

A policy (or any controller) proposes the next tendon command; :class:`CommandGuard` decides
what is sent. It knows what a deployed controller knows: the nominal design ``S`` (what the
scheduler was asked for, not the arm's true stiffness), its own commands ``D``, the measured
shape (chords ``b``, from the fold angles in ``joint_states``) and the measured tip. The same
object is used by the offline evaluations (:mod:`origami_ros.evaluation`,
:mod:`origami_ros.design.rollout`, ``origami-reach``) and by ``policy_node`` through
:class:`origami_ros.control.PolicyController`, batched over ``B`` arms (the node has one).

**Precision corrector** (:class:`CorrectorSettings`): once the measured tip is within
``radius_mm`` of the goal (or within ``release_factor * radius_mm`` while the policy idles,
its proposals moving no tendon more than ``idle_step_mm`` for ``idle_steps`` steps), the
policy's proposal is replaced by a damped-least-squares step on the *measured* tip error,
``dD = gain J^T (J J^T + lambda^2 I)^-1 (goal - tip)``, with ``J = d tip / d D`` by implicit
differentiation (:func:`origami_ros.model.sensitivity.tip_jacobian`) at the *measured* arm:
its chords, with the tendon modes read from them (:func:`measured_equilibrium`: kinematics
and the statics of :func:`measured_tensions`), and the nominal stiffness (``jacobian:
nominal``: at the nominal model's equilibrium of the current command, the older corrector).
Once engaged it keeps the arm out to ``release_factor * radius_mm``. With ``trust_region``
each step is judged by the measured error it gave: one that did not reduce it is undone and
the step bound halves, one that did doubles it (up to ``step_limit_mm``), and below
``min_step_mm`` the best command is held, so the approach never ends further from the goal
than the best point it measured. The step is scaled down as a whole so no tendon moves more
than the bound (at most ``step_limit_mm``), then kept in ``[0, d_max]``; a tendon that the
step would push past a limit (a stalled one pulling, a slack one releasing, one at 0 or
``d_max`` leaving the range) is left out and the step solved again with the others (an active
set: the clipped full step need not reduce the error, and at a range end it held an arm
3.7 mm short of a 1.1 mm bounded optimum, issue 11); inside
``deadband_mm`` it holds. The per-arm state of an approach starts afresh when the goal
changes or the current command is not what the guard sent last (a new episode). Where no
tendon moves the tip to first order (``J = 0``: every chord on a bound, e.g. the straight arm) the
policy's step is kept. With the measured tip in the loop it converges despite stiffness error as
long as ``J`` points the right way (a fixed-point iteration with contraction ``|I -
gain J_true J_nom^+|``), which ``test/test_safety_shield.py`` checks on an arm whose true stiffness
is not the nominal.

**Safety shield** (:class:`ShieldSettings`): before a command is sent, the arm it would give
is predicted and its clearance to the task's obstacles checked with a margin. The prediction
is the measured arm plus the nominal model's change: every arm segment end point is
``measured + (nominal(D_new) - nominal(D_now))``, where ``nominal(.)`` is the nominal model's
equilibrium followed quasi-statically along the commands actually sent (warm-started, one
batched solve per candidate) and ``measured`` is the forward kinematics of the measured chords.
On the exact model the prediction is exact; under stiffness error only the *change* over one
step (<= 5 mm per tendon) is mispredicted, not the arm's offset from the nominal shape. That
change can still be off by a millimetre or more where the real arm's joints start to fold or
its tendons stall at other tensions than the nominal's, so the prediction is made with a small
ensemble (``ensemble_rel``: the nominal design and the design scaled by ``1 -+ 0.2``, each
followed along the commands sent) and the smallest predicted distance counts. A
candidate is safe when its predicted smallest segment-obstacle distance is at least
``clearance + margin_mm`` (the 1 mm success clearance is never loosened), or, where the arm is
already closer than that, when it does not come closer. Candidates, tried in order of how much
of the proposed step they keep: the proposal, the step with one or two tendons held, each at
the ``scales`` fractions; holding the command (the arm stays where it is, quasi-statically) is
always safe. The first safe candidate is sent. If the measured chords do not reproduce the
measured tip (forward kinematics off by more than ``fk_tolerance_mm``), the state is not
trusted and the command is held.

Both parts can be switched off (``enabled: false``, or ``CommandGuard(..., shield=None)``); the
defaults come from ``config/safety_shield.yaml``.
"""
from __future__ import annotations

import itertools
from dataclasses import asdict, dataclass, fields

import numba
import numpy as np

from origami_ros.envs.collision import (
    ArmGeometry,
    arm_segments,
    obstacle_arrays,
    segment_rectangle_distance,
)
from origami_ros.envs.randomisation import perturbed_arm_model
from origami_ros.model import Equilibrium, ForwardModel
from origami_ros.model.energy import module_joint_terms
from origami_ros.model.kinematics import poses_many
from origami_ros.model.sensitivity import _dgds, tip_jacobian
from origami_ros.model.solver import SLACK, STALL, TAUT
from origami_ros.paths import load_config

__all__ = ['ShieldSettings', 'CorrectorSettings', 'CommandGuard', 'load_guard_settings',
           'guard_for_task', 'measured_equilibrium', 'measured_tensions']

# where the corrector's Jacobian is evaluated (CorrectorSettings.jacobian)
JACOBIAN_AT = ('measured', 'nominal')

# a tendon this far (mm) short of its command counts as stalled when the measured chords also
# say it pulls near the force limit (measured_equilibrium)
STALL_SHORTFALL_MM = 0.02

# ... and one this far beyond its command as slack when they say it pulls at most this share
# of the force limit
SLACK_RATIO = 0.02

# guard decisions per arm (``CommandGuard.last['mode']``)
POLICY, CORRECTOR, SHRUNK, HELD, UNTRUSTED = 0, 1, 2, 3, 4
MODE_NAMES = ('policy', 'corrector', 'shrunk', 'held', 'untrusted')


@dataclass(frozen=True)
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

    enabled: bool = True
    margin_mm: float = 0.5
    scales: tuple[float, ...] = (1.0, 0.5, 0.25)
    fk_tolerance_mm: float = 1.0
    approach_factor: float = 1.0
    ensemble_rel: float = 0.2

    def __post_init__(self):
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
            corrector before issue 11's last round; an ablation).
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

    enabled: bool = True
    radius_mm: float = 10.0
    gain: float = 0.8
    damping: float = 0.05
    deadband_mm: float = 0.1
    jacobian: str = 'measured'
    tendon_tolerance_mm: float = 1.0
    release_factor: float = 2.0
    trust_region: bool = True
    min_step_mm: float = 0.02
    stall_ratio: float = 0.9
    idle_steps: int = 3
    idle_step_mm: float = 0.25

    def __post_init__(self):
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


def _settings(cls, cfg: dict | None, what: str):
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


def measured_tensions(model: ForwardModel, chords: np.ndarray, psi: np.ndarray,
                      stiffness: np.ndarray) -> np.ndarray:
    """Tendon tensions that hold the measured chords in equilibrium, (3,) (NaN: not seen).

    At an equilibrium every free chord ``jk`` (strictly between its bounds) of face ``k``
    satisfies ``g_jk + T_k = 0`` (:mod:`origami_ros.model.sensitivity`), ``g`` the energy
    gradient: the spherical-joint term (exact, :func:`~origami_ros.model.energy.
    module_joint_terms`) plus ``1/2 s_jk d(gamma^2)/db``. So the chords and a stiffness give
    each face's tension: the mean of ``-g_jk`` over its free chords. A stalled tendon pulls
    with the force limit, a taut one below it, a slack one with none.

    Args:
        model: the forward model (kernels and parameters).
        chords: (N, 3) measured chords, mm.
        psi: (N, 3) FK angles near the measured shape (an equilibrium's), start of the FK.
        stiffness: (3N,) the stiffness to assume (the nominal design).

    Returns:
        (3,) tension per tendon, model units per mm; NaN for a face without a free chord or
        where the FK fails.
    """
    tabs, chir, prm = model._arm
    p = model.params
    n = model.n
    b = np.ascontiguousarray(chords, dtype=np.float64).reshape(n, 3)
    ps = np.ascontiguousarray(psi, dtype=np.float64).reshape(n, 3)
    s = np.asarray(stiffness, dtype=np.float64).reshape(n, 3)
    g = np.zeros((n, 3))
    for j in range(n):
        ok, _, _, grad, _, _ = module_joint_terms(b[j].copy(), ps[j].copy(), tabs, chir[j], prm)
        if not ok:
            return np.full(3, np.nan)
        g[j] = grad
    dg = np.zeros((n, 3))
    _dgds(b, p.b_ini, dg)
    g += s * dg
    tol = 1e-6 * p.b_ini
    free = (b > p.b_min + tol) & (b < p.b_ini - tol)
    cnt = free.sum(axis=0)
    tot = np.where(free, -g, 0.0).sum(axis=0)
    return np.where(cnt > 0, tot / np.maximum(cnt, 1), np.nan)


def measured_equilibrium(e: Equilibrium, chords: np.ndarray, command: np.ndarray,
                         b_ini: float, tolerance_mm: float,
                         tension_ratio: np.ndarray | None = None,
                         stall_ratio: float = 0.9) -> Equilibrium:
    """The measured arm as an equilibrium to differentiate at (one arm, unbatched).

    The corrector's Jacobian belongs to the arm that is there, not to the nominal model's
    equilibrium of the same command: under a stiffness error the two differ in shape and, worse,
    in which chords sit on a bound and which tendons stall, and a Jacobian of the wrong active
    set points the wrong way (measured on 6 random arms 10 % off their design: ``J`` at the
    nominal equilibrium off by 7.5-77 %, at the measured chords with the nominal stiffness by
    0.2-0.9 %). The tendon modes are read from the measured chords: face shortening
    ``N b_ini - sum_j b_jk`` short of the command by more than ``tolerance_mm`` = stalled (the
    achieved displacement is then the shortening), beyond it by more = slack, else taut.

    Args:
        e: the nominal equilibrium of the current command (its FK angles start the FK at the
            measured chords; stiffness, the nominal design).
        chords: (N, 3) measured chords, mm.
        command: (3,) current command, mm.
        b_ini: straight chord length, mm.
        tolerance_mm: taut band of the face shortening around the command, mm.
        tension_ratio: (3,) the measured tensions as shares of the force limit
            (:func:`measured_tensions`; NaN: not seen), or None (kinematics alone).
        stall_ratio: inside the band, a tendon short of its command that pulls at least this
            share of the force limit is stalled.

    Returns:
        An :class:`Equilibrium` with the measured chords, modes, shortening and displacement.
    """
    b = np.asarray(chords, dtype=np.float64)
    d = np.asarray(command, dtype=np.float64)
    fs = b.shape[0] * b_ini - b.sum(axis=0)
    stall = fs < d - tolerance_mm
    slack = fs > d + tolerance_mm
    if tension_ratio is not None:
        r = np.asarray(tension_ratio, dtype=np.float64)
        seen = np.isfinite(r)
        # short of the command and pulling at the force limit: stalled; beyond the command
        # and pulling (next to) nothing: slack
        stall |= seen & (fs < d - STALL_SHORTFALL_MM) & (r >= stall_ratio)
        slack |= seen & (fs > d + STALL_SHORTFALL_MM) & (r <= SLACK_RATIO)
    mode = np.where(stall, STALL, np.where(slack, SLACK, TAUT))
    return Equilibrium(**{**e.__dict__, 'chords': b.copy(), 'mode': mode.astype(e.mode.dtype),
                          'face_shortening': fs, 'tendon_displacement': np.minimum(d, fs)})


def _candidate_factors(scales: tuple[float, ...]) -> np.ndarray:
    """Per-tendon factors of the proposed step, (C, 3), most of the step kept first."""
    masks = [np.array(m, dtype=float) for m in itertools.product((1.0, 0.0), repeat=3)
             if any(m)]
    cand = {tuple(s * m) for s in scales for m in masks}
    # prefer what keeps most of the step: fewest held tendons, then the largest fraction
    return np.array(sorted(cand, key=lambda f: (-np.count_nonzero(f), -max(f), f)))


class CommandGuard:
    """Corrector, then shield, on the commands proposed for ``B`` arms (module docstring).

    Args:
        obstacles: the task's obstacles (``TaskSpec.obstacles``; empty: nothing to shield).
        n_modules: N.
        shield: shield settings, or None (off).
        corrector: corrector settings, or None (off).
        step_limit_mm: largest change of a command per step, mm.
        d_max_mm: commands stay in ``[0, d_max_mm]``.
        model: the nominal forward model (default: ``config/model.yaml``).
    """

    def __init__(self, obstacles, n_modules: int, shield: ShieldSettings | None = None,
                 corrector: CorrectorSettings | None = None, step_limit_mm: float = 5.0,
                 d_max_mm: float = 170.0, model: ForwardModel | None = None):
        self.model = model or ForwardModel(n_modules=n_modules)
        if self.model.n != n_modules:
            raise ValueError(f'model has {self.model.n} modules, expected {n_modules}')
        self.n = int(n_modules)
        self.obstacles = obstacle_arrays(obstacles)
        self.shield = shield if shield is not None and shield.enabled else None
        self.corrector = corrector if corrector is not None and corrector.enabled else None
        if not (np.isfinite(step_limit_mm) and step_limit_mm > 0.0):
            raise ValueError(f'step_limit_mm must be > 0, got {step_limit_mm!r}')
        self.step_limit_mm = float(step_limit_mm)
        self.d_max_mm = float(min(d_max_mm, self.model.params.d_max))
        p = self.model.params
        self.geometry = ArmGeometry(r=p.r, plate_thickness=p.plate_thickness,
                                    protrusion=p.protrusion, outline_margin=p.outline_margin,
                                    clearance=p.clearance)
        self.threshold_mm = p.clearance + (self.shield.margin_mm if self.shield else 0.0)
        self._factors = _candidate_factors(self.shield.scales) if self.shield else None
        # the shield's predictors: (stiffness factor, model); the nominal design first
        self._members: list[tuple[float, ForwardModel]] = [(1.0, self.model)]
        if self.shield is not None and self.shield.ensemble_rel > 0.0:
            wide = perturbed_arm_model(self.model)
            self._members += [(1.0 - self.shield.ensemble_rel, wide),
                              (1.0 + self.shield.ensemble_rel, wide)]
        self._tracked: dict[float, Equilibrium] = {}   # equilibria of the current commands
        self._approach: dict | None = None                 # corrector state per arm
        self.last: dict = {}

    @property
    def active(self) -> bool:
        """Whether anything is checked or corrected at all."""
        return self.corrector is not None or (self.shield is not None and len(self.obstacles) > 0)

    def settings(self) -> dict:
        """The settings as plain data (for results files)."""
        return {'shield': asdict(self.shield) if self.shield else None,
                'corrector': asdict(self.corrector) if self.corrector else None}

    # ------------------------------------------------------------------ nominal tracking
    def _nominal(self, d_cur: np.ndarray, S: np.ndarray, member: int = 0) -> Equilibrium:
        """Equilibria of a predictor at the current commands, re-solved where not tracked.

        The tracked equilibria follow the commands the guard let through; an arm whose command
        or design differs from the tracked one (a new episode, a command changed elsewhere) is
        solved again from the straight arm along the straight path to its command.

        Args:
            d_cur: (B, 3) current commands, mm.
            S: (B, 3N) the nominal design.
            member: index into the predictors (0: the nominal model and design).
        """
        factor, model = self._members[member]
        S = S * factor
        B = d_cur.shape[0]
        eq = self._tracked.get(factor)
        if eq is None or len(eq) != B:
            stale = np.ones(B, dtype=bool)
        else:
            stale = (np.abs(eq.command - d_cur).max(axis=1) > 1e-9) | \
                (np.abs(eq.stiffness - S).max(axis=1) > 1e-12)
        if stale.all():
            self._tracked[factor] = model.solve_batch(d_cur, S)
        elif stale.any():
            fresh = model.solve_batch(d_cur[stale], S[stale])
            for f in fields(Equilibrium):
                getattr(eq, f.name)[stale] = getattr(fresh, f.name)
        return self._tracked[factor]

    def _measured_segments(self, chords: np.ndarray, tip: np.ndarray, eq: Equilibrium):
        """Segments of the measured arm (FK of its chords) and whether they are trusted."""
        B = chords.shape[0]
        plates = np.zeros((B, self.n + 1, 4, 4))
        tips = np.zeros((B, 4, 4))
        prev = numba.get_num_threads()
        if B < 16 and prev > 1:         # a small batch: waking numba's workers costs more
            numba.set_num_threads(1)
        try:
            poses_many(np.ascontiguousarray(chords, dtype=np.float64),
                       np.ascontiguousarray(eq.psi, dtype=np.float64), self.model._arm,
                       plates, tips)
        finally:
            if numba.get_num_threads() != prev:
                numba.set_num_threads(prev)
        ok = np.linalg.norm(tips[:, :3, 3] - tip, axis=1) <= self.shield.fk_tolerance_mm
        return arm_segments(plates, self.geometry), ok

    def _distance(self, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        """Smallest segment-obstacle distance (..., M, 3) segments -> (...), mm."""
        d = segment_rectangle_distance(p0[..., None, :], p1[..., None, :], self.obstacles)
        return d.min(axis=(-2, -1))

    # ------------------------------------------------------------------ the corrector
    def _approach_state(self, d_cur: np.ndarray, goal: np.ndarray) -> dict:
        """Per-arm state of the corrector's approach, reset where a new one starts.

        An arm starts afresh (not engaged, full step bound, no best command) when the batch
        size changed, its goal changed, or its current command is not what the guard sent last
        (a new episode, a command changed elsewhere).
        """
        B = d_cur.shape[0]
        st = self._approach
        if st is None or len(st['engaged']) != B:
            st = self._approach = {
                'sent': np.full((B, 3), np.nan), 'goal': np.full((B, 3), np.nan),
                'engaged': np.zeros(B, dtype=bool), 'rho': np.full(B, self.step_limit_mm),
                'best_err': np.full(B, np.inf), 'best_cmd': d_cur.copy(),
                'judge': np.zeros(B, dtype=bool), 'idle': np.zeros(B, dtype=np.int64)}
        fresh = ~(np.all(np.abs(st['sent'] - d_cur) <= 1e-9, axis=1)
                  & np.all(np.abs(st['goal'] - goal) <= 1e-9, axis=1))
        st['engaged'][fresh] = False
        st['rho'][fresh] = self.step_limit_mm
        st['best_err'][fresh] = np.inf
        st['best_cmd'][fresh] = d_cur[fresh]
        st['judge'][fresh] = False
        st['idle'][fresh] = 0
        st['goal'][:] = goal
        return st

    def _correct(self, d_cur, prop, tip, goal, eq, chords, S) -> tuple[np.ndarray, np.ndarray]:
        c = self.corrector
        b_ini = self.model.params.b_ini
        err = goal - tip
        dist = np.linalg.norm(err, axis=1)
        st = self._approach_state(d_cur, goal)
        # the policy idles (its proposal barely moves the arm) short of the goal: engage too
        idle = np.abs(prop - d_cur).max(axis=1) < c.idle_step_mm
        st['idle'][:] = np.where(idle, st['idle'] + 1, 0)
        near = dist < c.release_factor * c.radius_mm
        on = np.where(st['engaged'], near,
                      (dist < c.radius_mm) | (near & (st['idle'] >= c.idle_steps)))
        st['engaged'][:] = on
        out = prop.copy()
        for i in np.nonzero(on)[0]:
            if c.trust_region:
                if dist[i] < st['best_err'][i]:          # the best measured so far: keep it
                    if st['judge'][i]:
                        st['rho'][i] = min(2.0 * st['rho'][i], self.step_limit_mm)
                    st['best_err'][i] = dist[i]
                    st['best_cmd'][i] = d_cur[i]
                elif st['judge'][i]:                     # the last step did not help: undo
                    tried = np.abs(d_cur[i] - st['best_cmd'][i]).max()   # it, as applied
                    st['rho'][i] = 0.5 * (tried if tried > 0.0 else st['rho'][i])
                    st['judge'][i] = False
                    out[i] = st['best_cmd'][i]
                    continue
                st['judge'][i] = False
                if st['rho'][i] < c.min_step_mm:         # a local minimum: hold the best
                    out[i] = st['best_cmd'][i]
                    continue
            if dist[i] <= c.deadband_mm:
                out[i] = d_cur[i]
                continue
            try:
                e = eq[i]
                if c.jacobian == 'measured':
                    ratio = measured_tensions(self.model, chords[i], e.psi, S[i]) / \
                        self.model.params.force_limit
                    e = measured_equilibrium(e, chords[i], d_cur[i], b_ini,
                                             c.tendon_tolerance_mm, ratio, c.stall_ratio)
                target, gap = self._dls_target(d_cur[i], err[i], e)
            except (ValueError, np.linalg.LinAlgError):   # no Jacobian here: the policy's step
                on[i] = False
                continue
            delta = target - d_cur[i]
            big = np.abs(delta).max()
            if big < 1e-9:      # no tendon moves the tip here (chords on their bounds): the
                on[i] = False   # policy's step, not a hold that would never end
                continue
            bound = st['rho'][i] if c.trust_region and not gap else self.step_limit_mm
            if big > bound:
                delta *= bound / big
            out[i] = np.clip(d_cur[i] + delta, 0.0, self.d_max_mm)
            # a step through a stalled tendon's excess command or a slack tendon's slack moves
            # the tip only once that gap is crossed: not judged (it would look like a failure)
            st['judge'][i] = c.trust_region and not gap
        return out, on

    def _dls_target(self, d_cur: np.ndarray, err: np.ndarray, e: Equilibrium
                    ) -> tuple[np.ndarray, bool]:
        """Commands (3,) mm the damped-least-squares step on ``err`` (3,) mm aims at.

        Also returns whether the step goes through a gap (a released stalled or a pulled slack
        tendon whose command is not where it acts: the tip moves only once that is crossed).

        A stalled tendon (its motor at the force limit, the command beyond what it achieves)
        moves the tip only once released below its achieved displacement: its column is the
        taut tendon's there (one-sided), used only for a release, whose target is counted from
        the achieved displacement; a stalled tendon that would have to pull further keeps its
        command and drops out of the step.
        """
        c = self.corrector
        lam2 = c.damping ** 2
        mode = np.asarray(e.mode)
        stalled = mode == STALL
        slack = mode == SLACK
        one_sided = stalled | slack

        def dls(out):
            # a one-sided tendon that is not left out acts as a taut one (a stalled one
            # released, a slack one pulled taut); one left out keeps its state, so the
            # Jacobian of the others is the one with it stalled / slack
            m = np.where(one_sided & ~out, TAUT, mode)
            J = tip_jacobian(self.model, Equilibrium(**{**e.__dict__, 'mode': m}))[:, -3:]
            J = np.where(out[None, :], 0.0, J)
            return c.gain * J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(3), err)

        # a stalled tendon cannot pull further, a slack one cannot push, and no tendon goes
        # beyond its range [0, d_max]: solve without the tendons whose step would (an active
        # set; clipping the full step instead leaves the others' share of it, which need not
        # reduce the error and stalled the trust region at a bound)
        at_lo = d_cur <= 1e-9
        at_hi = d_cur >= self.d_max_mm - 1e-9
        out = np.zeros(3, dtype=bool)
        for _ in range(3):
            step = dls(out)
            more = ~out & (((stalled | at_hi) & (step > 0.0)) | ((slack | at_lo) & (step < 0.0)))
            if not more.any():
                break
            out |= more
        # a released stalled tendon counts from its achieved displacement, a slack one that
        # pulls from where it is taut again (its face's shortening)
        op = np.where(stalled & ~out, np.asarray(e.tendon_displacement),
                      np.where(slack & ~out, np.asarray(e.face_shortening), d_cur))
        gap = bool(np.any(np.abs(op - d_cur) > STALL_SHORTFALL_MM))
        return np.where(out, d_cur, op + step), gap

    # ------------------------------------------------------------------ the guard
    def filter(self, d_cur, proposed, chords, tip, stiffness, goal) -> np.ndarray:
        """The commands to send for ``B`` arms.

        Args:
            d_cur: (B, 3) the current commands (what the arm was last told), mm.
            proposed: (B, 3) the proposed commands (within ``step_limit_mm`` of ``d_cur`` and
                in ``[0, d_max]``: the caller's clamp), mm.
            chords: (B, N, 3) measured chords, mm.
            tip: (B, 3) measured tip, mm.
            stiffness: (B, 3N) the nominal design.
            goal: (B, 3) goals, mm.

        Returns:
            (B, 3) commands: per tendon between ``d_cur`` and a step of at most
            ``step_limit_mm``, in ``[0, d_max]``. ``self.last`` holds per-arm ``mode``
            (:data:`MODE_NAMES` indices), ``predicted_distance_mm`` and the settings used.

        Raises:
            ValueError: inconsistent shapes or non-finite input.
        """
        d_cur = np.asarray(d_cur, dtype=np.float64).reshape(-1, 3)
        B = d_cur.shape[0]
        prop = np.asarray(proposed, dtype=np.float64).reshape(B, 3)
        chords = np.asarray(chords, dtype=np.float64).reshape(B, self.n, 3)
        tip = np.asarray(tip, dtype=np.float64).reshape(B, 3)
        S = np.asarray(stiffness, dtype=np.float64).reshape(B, 3 * self.n)
        goal = np.asarray(goal, dtype=np.float64).reshape(B, 3)
        for name, v in (('d_cur', d_cur), ('proposed', prop), ('chords', chords), ('tip', tip),
                        ('stiffness', S), ('goal', goal)):
            if not np.all(np.isfinite(v)):
                raise ValueError(f'command guard: {name} is not finite')
        mode = np.full(B, POLICY)
        pred = np.full(B, np.inf)
        if not self.active:
            self.last = {'mode': mode, 'predicted_distance_mm': pred}
            return prop.copy()
        eq = self._nominal(d_cur, S)
        if self.corrector is not None:
            prop, on = self._correct(d_cur, prop, tip, goal, eq, chords, S)
            mode[on] = CORRECTOR
        # the caller's limits, whoever proposed
        prop = np.clip(np.clip(prop, d_cur - self.step_limit_mm, d_cur + self.step_limit_mm),
                       0.0, self.d_max_mm)
        if self.shield is None or len(self.obstacles) == 0:
            self._tracked[1.0] = self.model.solve_batch(prop, S, start=eq)
            out = prop
        else:
            out = self._shield(d_cur, prop, chords, tip, S, eq, mode, pred)
        if self._approach is not None:
            self._approach['sent'][:] = out
        self.last = {'mode': mode, 'predicted_distance_mm': pred}
        return out

    def filter_one(self, d_cur, proposed, chords, tip, stiffness, goal) -> np.ndarray:
        """:meth:`filter` for one arm: (3,), (3,), (N, 3), (3,), (3N,), (3,) -> (3,) mm.

        The hook of :class:`origami_ros.control.PolicyController` (``policy_node``).
        """
        return self.filter(np.reshape(d_cur, (1, 3)), np.reshape(proposed, (1, 3)),
                           np.reshape(chords, (1, self.n, 3)), np.reshape(tip, (1, 3)),
                           np.reshape(stiffness, (1, 3 * self.n)), np.reshape(goal, (1, 3)))[0]

    def _shield(self, d_cur, prop, chords, tip, S, eq, mode, pred):
        """Pick the first safe candidate per arm (module docstring); fills ``mode``/``pred``.

        Returns the commands (B, 3); the predictors' tracked equilibria move to them.
        """
        (m0, m1), trusted = self._measured_segments(chords, tip, eq)
        now = self._distance(m0, m1)                      # measured clearance (B,)
        need = np.minimum(self.threshold_mm, now)         # closer already: do not come closer
        members = []                                      # (factor, model, eq now, segments)
        for k, (factor, model) in enumerate(self._members):
            e = eq if k == 0 else self._nominal(d_cur, S, k)
            members.append((factor, model, e, arm_segments(e.plate_poses, self.geometry)))
        chosen = [Equilibrium(**{f.name: np.array(getattr(e, f.name), copy=True)
                                 for f in fields(Equilibrium)}) for _, _, e, _ in members]
        out = d_cur.copy()
        todo = trusted & np.any(np.abs(prop - d_cur) > 0.0, axis=1)
        mode[~trusted] = UNTRUSTED
        pred[~trusted] = now[~trusted]
        pred[trusted & ~todo] = now[trusted & ~todo]
        step = prop - d_cur
        a = self.shield.approach_factor
        for c, f in enumerate(self._factors):
            idx = np.nonzero(todo)[0]
            if idx.size == 0:
                break
            cand = np.clip(d_cur[idx] + f * step[idx], 0.0, self.d_max_mm)
            dist = np.full(idx.size, np.inf)
            conv = np.ones(idx.size, dtype=bool)
            sols = []
            for factor, model, e, (n0, n1) in members:
                sol = model.solve_batch(cand, S[idx] * factor, start=e[idx])
                c0, c1 = arm_segments(sol.plate_poses, self.geometry)
                dist = np.minimum(dist, self._distance(m0[idx] + (c0 - n0[idx]),
                                                       m1[idx] + (c1 - n1[idx])))
                conv &= sol.converged
                sols.append(sol)
            # an approach may be larger on the real arm than predicted: count it 1 + a times
            ok = conv & (dist - a * np.maximum(now[idx] - dist, 0.0) >= need[idx])
            take = idx[ok]
            out[take] = cand[ok]
            pred[take] = dist[ok]
            if c > 0:
                mode[take] = SHRUNK
            for nom, sol in zip(chosen, sols):
                for fl in fields(Equilibrium):
                    getattr(nom, fl.name)[take] = getattr(sol, fl.name)[ok]
            todo[take] = False
        held = np.nonzero(todo)[0]
        mode[held] = HELD
        pred[held] = now[held]
        for (factor, _, _, _), nom in zip(members, chosen):
            self._tracked[factor] = nom
        return out


def guard_for_task(spec, shield: ShieldSettings | None, corrector: CorrectorSettings | None,
                   model: ForwardModel | None = None) -> CommandGuard:
    """A :class:`CommandGuard` for a task (its obstacles, step limit and displacement range).

    Args:
        spec: a :class:`~origami_ros.envs.tasks.TaskSpec`.
        shield: shield settings or None.
        corrector: corrector settings or None.
        model: the nominal model (default from config).

    Returns:
        The guard.
    """
    return CommandGuard(spec.obstacles, spec.n_modules, shield=shield, corrector=corrector,
                        step_limit_mm=spec.action_max_mm, d_max_mm=spec.d_max_mm, model=model)

