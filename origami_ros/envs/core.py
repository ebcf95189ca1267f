"""Batched reaching dynamics shared by the Gymnasium env and the Stable-Baselines3 VecEnv.

One :class:`ReachCore` holds B arms; :meth:`step` advances them all with one
``ForwardModel.solve_batch`` warm-started from their previous equilibria.

Every arm has its own goal (the task's goal unless a goal sampler is set). With a goal sampler
(:meth:`ReachCore.set_goal_sampler`, the any-goal controller) each episode draws its goal, its
design and a plan hint at reset; the hint is appended to the observation, relative to the
current command (:func:`origami_ros.envs.goals.relative_hint`).

Two training-only options (both off unless given; the exact-design evaluation uses neither):
- ``randomisation``: each episode runs on a drawn arm that differs from the observed design
  (:mod:`origami_ros.envs.randomisation`).
- ``safety_margin_mm`` / ``safety_cost``: a step whose arm is closer than the margin to an
  obstacle (but not colliding, i.e. outside the 1 mm clearance) costs ``safety_cost``; the
  success and collision rules are unchanged.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from origami_ros.model import Equilibrium, ForwardModel
from origami_ros.model.warm_batch import WarmBatch

from .arm_kernels import BoxSet, arm_collisions
from .goals import HINT_SIZE, GoalLibrary, relative_hint
from .randomisation import Randomisation, perturbed_arm_model
from .tasks import TaskSpec, build_observation, observation_size

if TYPE_CHECKING:
    from numpy.typing import ArrayLike


class ReachCore:
    """B arms doing one task. Shapes: actions (B, 3) in [-1, 1]; stiffness (B, 3N)."""

    def __init__(self, task: TaskSpec, n_envs: int, model: ForwardModel | None = None,
                 randomisation: Randomisation | None = None, seed: int | None = None,
                 safety_margin_mm: float = 0.0, safety_cost: float = 0.0):
        self.task = task
        self.n = task.n_modules
        self.B = int(n_envs)
        self.model = model or ForwardModel(n_modules=self.n)
        if self.model.n != self.n:
            raise ValueError(f'model has {self.model.n} modules, task expects {self.n}')
        self.obs_size = observation_size(self.n)
        s_mid = 0.5 * (self.model.params.s_min + self.model.params.s_max)
        self.stiffness = np.full((self.B, 3 * self.n), s_mid)
        self.d_cmd = np.zeros((self.B, 3))
        self.steps = np.zeros(self.B, dtype=np.int64)
        self._straight: dict = {}
        # the arms' solver state, advanced in place by step (what eq packs on demand)
        self._warm = WarmBatch(self.B, self.n)
        self._started = False       # the first reset loaded every arm
        self.goal = np.tile(np.asarray(task.goal, dtype=np.float64), (self.B, 1))   # (B, 3) mm
        self.goal_sampler: GoalLibrary | None = None
        self.hint: np.ndarray | None = None                                         # (B, 6) mm
        self.goal_rng = np.random.default_rng(0)
        active = randomisation is not None and randomisation.active
        self.randomisation = randomisation if active else None
        self.rng = np.random.default_rng(seed)
        self.safety_margin_mm = float(safety_margin_mm)
        self.safety_cost = float(safety_cost)
        p = self.model.params
        if self.randomisation is not None:
            # the true stiffness may leave the design range: the physics model accepts it
            self.physics = perturbed_arm_model(self.model)
        else:
            self.physics = self.model
        # the arm each episode runs on (nominal unless randomised; see _draw_errors)
        self.true_stiffness = self.stiffness.copy()
        self.force_limit = np.full(self.B, p.force_limit)
        self.kappa = np.full(self.B, p.kappa)
        self.tendon_offset = np.zeros((self.B, 3))
        self.fixed_arms = False      # use_true_arms: given true arms, kept over resets
        self._box_src = self._box_set = None   # _boxes: the obstacles' box rows, built once

    def use_true_arms(self, stiffness: ArrayLike, force_limit: ArrayLike, kappa: ArrayLike,
                      tendon_offset: ArrayLike) -> None:
        """Run every arm as given from now on (kept over resets; replaces any randomisation).

        The arrays of :func:`origami_ros.calibration.control.true_arm_arrays`: a true arm file
        run by a controller whose model is another arm file. Shapes (B, 3N), (B,), (B,), (B, 3).
        """
        self.physics = perturbed_arm_model(self.model)
        self.true_stiffness[:] = np.clip(np.asarray(stiffness, dtype=np.float64),
                                         self.physics.params.s_min, self.physics.params.s_max)
        self.force_limit[:] = force_limit
        self.kappa[:] = kappa
        self.tendon_offset[:] = tendon_offset
        self.fixed_arms = True

    # -------------------------------------------------------------- helpers
    def set_stiffness(self, S: ArrayLike, idx: ArrayLike | None = None) -> None:
        """Set the observed design of arms ``idx`` (all when None).

        Args:
            S: (3N,) or (len(idx), 3N) VSJ stiffness, within the model's stiffness range.
            idx: arm indices, or None for all arms.

        Raises:
            ValueError: when a stiffness is not finite or out of range.
        """
        S = np.asarray(S, dtype=np.float64)
        p = self.model.params
        if np.any(~np.isfinite(S)) or S.min() < p.s_min or S.max() > p.s_max:
            raise ValueError(f'stiffness must be finite and in [{p.s_min}, {p.s_max}]')
        if idx is None:
            self.stiffness[:] = S
        else:
            self.stiffness[idx] = S

    def set_goal_sampler(self, sampler: GoalLibrary, seed: int = 0) -> None:
        """Draw goal, design and plan hint per episode from ``sampler`` (from the next reset).

        Args:
            sampler: the goal library (its designs must have 3N entries).
            seed: seed of the draws.
        """
        if sampler.stiffness.shape[1] != 3 * self.n:
            raise ValueError(f'goal library designs have {sampler.stiffness.shape[1]} '
                             f'stiffnesses, the arm has {3 * self.n}')
        self.goal_sampler = sampler
        self.goal_rng = np.random.default_rng(seed)
        self.hint = np.zeros((self.B, HINT_SIZE))
        self.obs_size = observation_size(self.n) + HINT_SIZE

    @property
    def eq(self) -> Equilibrium | None:
        """The arms' current equilibria, batch B (None before the first :meth:`reset`).

        Packed from the solver state on first access after a step or reset (the arrays
        ``ForwardModel.solve_batch`` returns; :class:`~origami_ros.model.warm_batch.WarmBatch`);
        its ``stiffness`` is the design solved with (the true one under randomisation), or the
        observed design right after a reset.
        """
        return self._warm.equilibrium(self.model) if self._started else None

    @eq.setter
    def eq(self, eq: Equilibrium) -> None:
        """Continue every arm from the equilibria ``eq`` (batch B)."""
        self._warm.load(np.arange(self.B), eq)
        self._started = True

    def _straight_eq(self, S: np.ndarray) -> Equilibrium:
        """The straight arm at D = 0 (shape independent of stiffness; cached per batch size).

        Its ``stiffness`` is the first caller's (reset overwrites the rows it loads).
        """
        key = S.shape[0]
        if key not in self._straight:
            self._straight[key] = self.model.solve_batch(np.zeros((S.shape[0], 3)), S)
        return self._straight[key]

    def reset(self, idx: ArrayLike | None = None) -> None:
        """Reset arms ``idx`` (all when None) to the straight arm at D = 0."""
        if idx is None:
            idx = np.arange(self.B)
        idx = np.atleast_1d(idx)
        if len(idx) == 0:
            return
        if self.goal_sampler is not None:
            draw = self.goal_sampler.sample(self.goal_rng, len(idx))
            self.goal[idx] = draw['goal']
            self.set_stiffness(draw['stiffness'], idx)
            self.hint[idx] = draw['hint']
        if not self._started:
            self._warm.load(np.arange(self.B), self._straight_eq(self.stiffness))
            self._warm.stiffness[:] = self.stiffness
            self._started = True
        self._warm.load(idx, self._straight_eq(self.stiffness[idx]))
        self._warm.stiffness[idx] = self.stiffness[idx]
        self.d_cmd[idx] = 0.0
        self.steps[idx] = 0
        self._draw_errors(idx)

    def _draw_errors(self, idx: np.ndarray) -> None:
        """The true arm of the episodes starting now on arms ``idx`` (nominal if not random)."""
        if self.fixed_arms:
            return
        if self.randomisation is None:
            self.true_stiffness[idx] = self.stiffness[idx]
            return
        p = self.model.params
        e = self.randomisation.sample(self.rng, self.stiffness[idx], p.force_limit, p.kappa)
        self.true_stiffness[idx] = e['stiffness']
        self.force_limit[idx] = e['force_limit']
        self.kappa[idx] = e['kappa']
        self.tendon_offset[idx] = e['tendon_offset']

    def observation(self, idx: np.ndarray | None = None) -> np.ndarray:
        """Observations of all arms, (B, obs_size), or of arms ``idx`` only.

        The relative plan hint comes last, if any.
        """
        w = self._warm
        if idx is None:
            obs = build_observation(self.d_cmd, self.stiffness, w.chords, self.goal,
                                    w.tip_position)
            if self.hint is None:
                return obs
            return np.concatenate([obs, relative_hint(self.hint, self.d_cmd)], axis=1)
        obs = build_observation(self.d_cmd[idx], self.stiffness[idx], w.chords[idx],
                                self.goal[idx], w.tip_position[idx])
        if self.hint is None:
            return obs
        return np.concatenate([obs, relative_hint(self.hint[idx], self.d_cmd[idx])], axis=1)

    # -------------------------------------------------------------- dynamics
    def solve_true(self, D: np.ndarray, arms: ArrayLike | None = None,
                   start: Equilibrium | None = None) -> Equilibrium:
        """Equilibria of the arms as they really are at commands ``D`` (b, 3) mm.

        With randomisation: the true stiffness, force limit, joint stiffness and tendon zero
        offset of each arm (the physics the episode runs); without: the nominal model and
        design. ``arms``: indices of the b arms (default all B); ``start``: warm start.
        """
        sel = slice(None) if arms is None else np.asarray(arms)
        if self.randomisation is None and not self.fixed_arms:
            return self.model.solve_batch(D, self.stiffness[sel], start=start)
        d_true = np.clip(D + self.tendon_offset[sel], 0.0, self.task.d_max_mm)
        return self.physics.solve_batch(d_true, self.true_stiffness[sel], start=start,
                                        force_limit=self.force_limit[sel],
                                        kappa=self.kappa[sel])

    def _boxes(self) -> BoxSet:
        """The task's obstacles as box rows and bounds, prepared once per obstacle set."""
        obs = self.task.obstacles
        if self._box_src is not obs:
            self._box_set, self._box_src = BoxSet(obs), obs
        return self._box_set

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
        """Advance all arms. Returns (reward, terminated, truncated, info arrays dict)."""
        t = self.task
        a = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.B, 3), -1.0, 1.0)
        self.d_cmd = np.clip(self.d_cmd + t.action_max_mm * a, 0.0, t.d_max_mm)
        # solve_true(self.d_cmd, start=self.eq)'s solve, on the state in place
        w = self._warm
        if self.randomisation is None and not self.fixed_arms:
            w.solve(self.model, self.d_cmd, self.stiffness)
        else:
            w.solve(self.physics, np.clip(self.d_cmd + self.tendon_offset, 0.0, t.d_max_mm),
                    self.true_stiffness, self.force_limit, self.kappa)
        self.steps += 1
        tip = w.tip_position
        dx = tip - self.goal
        dist = np.sqrt(np.add.reduce(dx * dx, axis=1))   # np.linalg.norm's sum, unchecked
        margin = self.safety_margin_mm
        clearance = self.model.params.clearance
        safety = bool(t.obstacles) and self.safety_cost > 0.0 and margin > clearance
        if t.obstacles:
            # both clearances in one compiled pass over the arms' segments (the same answers
            # as collision.in_collision at each; test/unit/test_arm_kernels.py)
            hits = arm_collisions(w.plate_poses, self._boxes(),
                                  (clearance, margin) if safety else (clearance,))
            coll = hits[:, 0]
        else:
            coll = np.zeros(self.B, dtype=bool)
        near = dist < t.success_mm
        rw = t.reward
        reward = -rw.r_c * coll + rw.r_s * near + rw.r_d / (0.2 + dist)
        if safety:
            close = hits[:, 1] & ~coll
            reward = reward - self.safety_cost * close
        terminated = coll & t.terminate_on_collision
        truncated = (self.steps >= t.max_steps) & ~terminated
        info = {'tip_position': tip.copy(), 'distance': dist, 'collision': coll,
                'success': near & ~coll, 'converged': w.converged.copy()}
        return reward, terminated, truncated, info


def guarded_actions(core: ReachCore, actions: np.ndarray, guard: object) -> np.ndarray:
    """Actions (B, 3) in [-1, 1] after a command guard: every rollout's one conversion.

    The proposed commands ``d_cmd + action_max * a`` (clipped to ``[0, d_max]``) go through
    ``guard.filter`` (a :class:`~origami_ros.guard.command_guard.CommandGuard`, on the arms'
    chords, tips, nominal designs and goals); what it sends is returned as actions of ``core``.
    """
    step = core.task.action_max_mm
    a = np.clip(np.asarray(actions, dtype=np.float64).reshape(core.B, 3), -1.0, 1.0)
    prop = np.clip(core.d_cmd + step * a, 0.0, core.task.d_max_mm)
    cmd = guard.filter(core.d_cmd, prop, core.eq.chords, core.eq.tip_position, core.stiffness,
                       core.goal)
    return (cmd - core.d_cmd) / step
