"""Model-based command guard: a safety shield and a terminal precision corrector (no rclpy).

A policy (or any controller) proposes the next tendon command; :class:`CommandGuard` decides
what is sent. It knows what a deployed controller knows: the nominal design ``S`` (what the
scheduler was asked for, not the arm's true stiffness), its own commands ``D``, the measured
shape (chords ``b``, from the fold angles in ``joint_states``) and the measured tip. The same
object is used by the offline evaluations (:mod:`origami_ros.evaluation.rollout`,
:mod:`origami_ros.design.rollout`, ``origami-reach``) and by ``policy_node`` through
:class:`origami_ros.control.policy_controller.PolicyController`, batched over ``B`` arms (the
node has one).

:class:`CommandGuard` runs the corrector (:mod:`origami_ros.guard.corrector`), then the shield
(:mod:`origami_ros.guard.shield`); their settings are in :mod:`origami_ros.guard.settings`.
Both parts can be switched off (``enabled: false``, or ``CommandGuard(..., shield=None)``); the
defaults come from ``config/safety_shield.yaml``.
"""
from __future__ import annotations

from dataclasses import asdict
from typing import TYPE_CHECKING, Any

import numpy as np

from origami_ros.envs.collision import box_arrays
from origami_ros.guard.corrector import Corrector
from origami_ros.guard.settings import CORRECTOR, POLICY, CorrectorSettings, ShieldSettings
from origami_ros.guard.shield import NominalTracker, Shield
from origami_ros.model import ForwardModel
from origami_ros.units import D_MAX_MM

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from origami_ros.envs.tasks import TaskSpec

__all__ = ['CommandGuard', 'guard_for_task']


class CommandGuard:
    """Corrector, then shield, on the commands proposed for ``B`` arms (module docstring).

    Args:
        obstacles: the task's obstacles or a scene's boxes (``TaskSpec.obstacles``, anything
            :func:`~origami_ros.envs.collision.box_arrays` takes; empty: nothing to shield).
        n_modules: N.
        shield: shield settings, or None (off).
        corrector: corrector settings, or None (off).
        step_limit_mm: largest change of a command per step, mm.
        d_max_mm: commands stay in ``[0, d_max_mm]``.
        model: the nominal forward model (default: ``config/model.yaml``).
    """

    def __init__(self, obstacles: Any, n_modules: int, shield: ShieldSettings | None = None,
                 corrector: CorrectorSettings | None = None, step_limit_mm: float = 5.0,
                 d_max_mm: float = D_MAX_MM, model: ForwardModel | None = None):
        self.model = model or ForwardModel(n_modules=n_modules)
        if self.model.n != n_modules:
            raise ValueError(f'model has {self.model.n} modules, expected {n_modules}')
        self.n = int(n_modules)
        self.obstacles = box_arrays(obstacles)   # rectangles, boxes or a scene
        self.shield = shield if shield is not None and shield.enabled else None
        self.corrector = corrector if corrector is not None and corrector.enabled else None
        if not (np.isfinite(step_limit_mm) and step_limit_mm > 0.0):
            raise ValueError(f'step_limit_mm must be > 0, got {step_limit_mm!r}')
        self.step_limit_mm = float(step_limit_mm)
        self.d_max_mm = float(min(d_max_mm, self.model.params.d_max))
        # the shield's predictors (the nominal design first) and their equilibria
        self._tracker = NominalTracker(self.model,
                                       self.shield.ensemble_rel if self.shield else 0.0)
        self._shielding = (Shield(self.shield, self.obstacles, self.model, self._tracker,
                                  self.d_max_mm) if self.shield else None)
        self._correcting = (Corrector(self.corrector, self.model, self.step_limit_mm,
                                      self.d_max_mm) if self.corrector else None)
        self.last: dict = {}

    @property
    def active(self) -> bool:
        """Whether anything is checked or corrected at all."""
        return self.corrector is not None or (self.shield is not None and len(self.obstacles) > 0)

    def settings(self) -> dict:
        """The settings as plain data (for results files)."""
        return {'shield': asdict(self.shield) if self.shield else None,
                'corrector': asdict(self.corrector) if self.corrector else None}

    def filter(self, d_cur: ArrayLike, proposed: ArrayLike, chords: ArrayLike, tip: ArrayLike,
               stiffness: ArrayLike, goal: ArrayLike) -> np.ndarray:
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
        eq = self._tracker.at(d_cur, S)
        if self._correcting is not None:
            prop, on = self._correcting.correct(d_cur, prop, tip, goal, eq, chords, S)
            mode[on] = CORRECTOR
        # the caller's limits, whoever proposed
        prop = np.clip(np.clip(prop, d_cur - self.step_limit_mm, d_cur + self.step_limit_mm),
                       0.0, self.d_max_mm)
        if self._shielding is None or len(self.obstacles) == 0:
            self._tracker.tracked[1.0] = self.model.solve_batch(prop, S, start=eq)
            out = prop
        else:
            out = self._shielding.pick(d_cur, prop, chords, tip, S, eq, mode, pred)
        if self._correcting is not None:
            self._correcting.sent(out)
        self.last = {'mode': mode, 'predicted_distance_mm': pred}
        return out

    def filter_one(self, d_cur: ArrayLike, proposed: ArrayLike, chords: ArrayLike,
                   tip: ArrayLike, stiffness: ArrayLike, goal: ArrayLike) -> np.ndarray:
        """:meth:`filter` for one arm: (3,), (3,), (N, 3), (3,), (3N,), (3,) -> (3,) mm.

        The hook of :class:`origami_ros.control.policy_controller.PolicyController`
        (``policy_node``).
        """
        return self.filter(np.reshape(d_cur, (1, 3)), np.reshape(proposed, (1, 3)),
                           np.reshape(chords, (1, self.n, 3)), np.reshape(tip, (1, 3)),
                           np.reshape(stiffness, (1, 3 * self.n)), np.reshape(goal, (1, 3)))[0]


def guard_for_task(spec: TaskSpec, shield: ShieldSettings | None,
                   corrector: CorrectorSettings | None,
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
