"""Model-based command guard: a safety shield and a terminal precision corrector (no rclpy).

A policy (or any controller) proposes the next tendon command; :class:`CommandGuard` decides
what is sent. It knows what a deployed controller knows: the nominal design ``S`` (what the
scheduler was asked for, not the arm's true stiffness), its own commands ``D``, the measured
shape (chords ``b``, from the fold angles in ``joint_states``) and the measured tip. The same
object is used by the offline evaluations (:mod:`origami_ros.evaluation`,
:mod:`origami_ros.design.rollout`, ``origami-reach``) and by ``policy_node`` through
:class:`origami_ros.control.PolicyController`, batched over ``B`` arms (the node has one).

**Precision corrector** (:class:`CorrectorSettings`): once the measured tip is within
``radius_mm`` of the goal, the policy's proposal is replaced by a damped-least-squares step on
the *measured* tip error, ``dD = gain J^T (J J^T + lambda^2 I)^-1 (goal - tip)``, with ``J = d
tip / d D`` of the nominal model at the nominal equilibrium of the current command (implicit
differentiation through the equilibrium, :func:`origami_ros.model.sensitivity.tip_jacobian`).
The step is scaled down as a whole so no tendon moves more than ``step_limit_mm``, then kept in
``[0, d_max]``; inside ``deadband_mm`` it holds. Where no tendon moves the tip to first order
(``J = 0``: every chord on a bound, e.g. the straight arm) the policy's step is kept. With the
measured tip in the loop it converges despite stiffness error as long as the nominal ``J``
points the right way (a fixed-point iteration with contraction ``|I - gain J_true J_nom^+|``),
which ``test/test_safety_shield.py`` checks on an arm whose true stiffness is not the nominal.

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
from dataclasses import asdict, dataclass, fields, replace

import numba
import numpy as np

from origami_ros.envs.collision import (
    ArmGeometry,
    arm_segments,
    obstacle_arrays,
    segment_rectangle_distance,
)
from origami_ros.envs.randomisation import TRUE_STIFFNESS_RANGE
from origami_ros.model import Equilibrium, ForwardModel
from origami_ros.model.kinematics import poses_many
from origami_ros.model.sensitivity import tip_jacobian
from origami_ros.model.solver import STALL, TAUT
from origami_ros.paths import load_config

__all__ = ['ShieldSettings', 'CorrectorSettings', 'CommandGuard', 'load_guard_settings',
           'guard_for_task']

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
    approach_factor: float = 0.0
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
    """

    enabled: bool = True
    radius_mm: float = 10.0
    gain: float = 0.8
    damping: float = 0.05
    deadband_mm: float = 0.1

    def __post_init__(self):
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
            wide = ForwardModel(n_modules=self.n, params=replace(
                p, s_min=TRUE_STIFFNESS_RANGE[0], s_max=TRUE_STIFFNESS_RANGE[1]))
            self._members += [(1.0 - self.shield.ensemble_rel, wide),
                              (1.0 + self.shield.ensemble_rel, wide)]
        self._tracked: dict[float, Equilibrium] = {}   # equilibria of the current commands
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
    def _correct(self, d_cur, prop, tip, goal, eq) -> tuple[np.ndarray, np.ndarray]:
        c = self.corrector
        err = goal - tip
        dist = np.linalg.norm(err, axis=1)
        on = dist < c.radius_mm
        out = prop.copy()
        for i in np.nonzero(on)[0]:
            if dist[i] <= c.deadband_mm:
                out[i] = d_cur[i]
                continue
            try:
                target = self._dls_target(d_cur[i], err[i], eq[i])
            except (ValueError, np.linalg.LinAlgError):   # no Jacobian here: the policy's step
                on[i] = False
                continue
            delta = target - d_cur[i]
            big = np.abs(delta).max()
            if big < 1e-9:      # no tendon moves the tip here (chords on their bounds): the
                on[i] = False   # policy's step, not a hold that would never end
                continue
            if big > self.step_limit_mm:
                delta *= self.step_limit_mm / big
            out[i] = np.clip(d_cur[i] + delta, 0.0, self.d_max_mm)
        return out, on

    def _dls_target(self, d_cur: np.ndarray, err: np.ndarray, e: Equilibrium) -> np.ndarray:
        """Commands (3,) mm the damped-least-squares step on ``err`` (3,) mm aims at.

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

        def dls(pull):
            # a stalled tendon that is not released stays stalled (constant tension, its
            # displacement free): the Jacobian of the others is the one with it stalled
            m = np.where(stalled & ~pull, TAUT, mode)
            J = tip_jacobian(self.model, Equilibrium(**{**e.__dict__, 'mode': m}))[:, -3:]
            J = np.where(pull[None, :], 0.0, J)
            return c.gain * J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(3), err)

        step = dls(np.zeros(3, dtype=bool))
        pull = stalled & (step > 0.0)
        if pull.any():                          # cannot pull further: solve without them
            step = dls(pull)
        release = stalled & ~pull
        op = np.where(release, np.asarray(e.tendon_displacement), d_cur)
        return np.where(pull, d_cur, op + step)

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
            prop, on = self._correct(d_cur, prop, tip, goal, eq)
            mode[on] = CORRECTOR
        # the caller's limits, whoever proposed
        prop = np.clip(np.clip(prop, d_cur - self.step_limit_mm, d_cur + self.step_limit_mm),
                       0.0, self.d_max_mm)
        if self.shield is None or len(self.obstacles) == 0:
            self._tracked[1.0] = self.model.solve_batch(prop, S, start=eq)
            self.last = {'mode': mode, 'predicted_distance_mm': pred}
            return prop
        out = self._shield(d_cur, prop, chords, tip, S, eq, mode, pred)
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

