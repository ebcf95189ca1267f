"""The env's in-place warm solve against the ``solve_batch`` step it replaced (issue 25).

``ReachCore.step`` advances a :class:`~origami_ros.model.warm_batch.WarmBatch` instead of calling
``ForwardModel.solve_batch(D, S, start=previous)``; ``ReachCore.observation(idx)`` builds only
the rows it is asked for and the VecEnv's ``step_wait`` only the reset arms' observations. The
old core (its ``reset``, ``observation`` and ``step``, on ``solve_true``/``solve_batch``) and
the old ``step_wait`` are kept here as the reference: seeded rollouts (randomised arms with the
safety margin, and the exact design; 64 arms and a batch below numba's serial threshold) must
give the same observations, rewards, dones and infos, and ``core.eq`` every field of the old
equilibrium, to 1e-12 (they are in fact equal).
"""
from dataclasses import fields

import numpy as np
import pytest
from reference_vec_env import OldStepVecEnv, assert_same_steps

from origami_ros.envs.arm_kernels import arm_collisions
from origami_ros.envs.core import ReachCore
from origami_ros.envs.goals import GoalLibrary
from origami_ros.envs.randomisation import Randomisation
from origami_ros.envs.tasks import build_observation, load_task
from origami_ros.envs.vec_env import OrigamiReachVecEnv
from origami_ros.model import Equilibrium, ForwardModel
from origami_ros.model.warm_batch import WarmBatch

DR = {'enabled': True, 'stiffness_abs': 0.05, 'stiffness_rel': 0.1, 'force_limit_rel': 0.05,
      'kappa_rel': 0.05, 'tendon_offset_mm': 0.5}


class _OldCore(ReachCore):
    """ReachCore's reset, observation and step before the in-place solve (the reference)."""

    def reset(self, idx=None):
        if idx is None:
            idx = np.arange(self.B)
        idx = np.atleast_1d(idx)
        if len(idx) == 0:
            return
        straight = self._old_straight(self.stiffness[idx])
        if getattr(self, 'old_eq', None) is None:
            self.old_eq = self._old_straight(self.stiffness)
        for name, val in straight.__dict__.items():
            getattr(self.old_eq, name)[idx] = val
        self.d_cmd[idx] = 0.0
        self.steps[idx] = 0
        self._draw_errors(idx)

    def _old_straight(self, S):
        key = S.shape[0]
        if key not in self._straight:
            self._straight[key] = self.model.solve_batch(np.zeros((S.shape[0], 3)), S)
        eq = self._straight[key]
        return Equilibrium(**{**eq.__dict__, 'stiffness': S.copy()})

    def observation(self, idx=None):
        assert idx is None      # the old VecEnv asked for all rows
        return build_observation(self.d_cmd, self.stiffness, self.old_eq.chords, self.goal,
                                 self.old_eq.tip_position)

    def step(self, actions):
        t = self.task
        a = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.B, 3), -1.0, 1.0)
        self.d_cmd = np.clip(self.d_cmd + t.action_max_mm * a, 0.0, t.d_max_mm)
        eq = self.solve_true(self.d_cmd, start=self.old_eq)
        self.old_eq = eq
        self.steps += 1
        tip = eq.tip_position
        dist = np.linalg.norm(tip - self.goal, axis=1)
        clearance = self.model.params.clearance
        safety = bool(t.obstacles) and self.safety_cost > 0.0 and self.safety_margin_mm > clearance
        if t.obstacles:
            hits = arm_collisions(eq.plate_poses, self._boxes(),
                                  (clearance, self.safety_margin_mm) if safety else (clearance,))
            coll = hits[:, 0]
        else:
            coll = np.zeros(self.B, dtype=bool)
        near = dist < t.success_mm
        rw = t.reward
        reward = -rw.r_c * coll + rw.r_s * near + rw.r_d / (0.2 + dist)
        if safety:
            reward = reward - self.safety_cost * (hits[:, 1] & ~coll)
        terminated = coll & t.terminate_on_collision
        truncated = (self.steps >= t.max_steps) & ~terminated
        info = {'tip_position': tip.copy(), 'distance': dist, 'collision': coll,
                'success': near & ~coll, 'converged': eq.converged.copy()}
        return reward, terminated, truncated, info


class _OldVecEnv(OldStepVecEnv):
    """The VecEnv on the old core, with its step before the reset rows' own observation."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        c = self.core
        old = _OldCore(c.task, c.B, model=c.model, randomisation=c.randomisation, seed=kw['seed'],
                       safety_margin_mm=c.safety_margin_mm, safety_cost=c.safety_cost)
        self.core = old


def _rollout(old: bool, task: str, B: int, steps: int, randomised: bool):
    cls = _OldVecEnv if old else OrigamiReachVecEnv
    rnd = Randomisation.from_config(DR) if randomised else None
    v = cls(B, task, randomisation=rnd, seed=7, safety_margin_mm=3.0, safety_cost=1.0)
    rng = np.random.default_rng(11)
    v.set_designs(rng.uniform(0.4, 2.5, (B, 15)))
    out, eqs = [v.reset()], []
    for k in range(steps):
        if k == steps // 2:     # a new design mid-way (co-optimisation), then a full reset
            v.set_designs(rng.uniform(0.4, 2.5, (B, 15)))
            out.append((v.reset(), None, None, None))
            eqs.append(_copy(v.core.old_eq if old else v.core.eq))
        # pushes toward the wall: the rollout has collisions, margin costs, resets of some arms
        v.step_async(np.clip(rng.normal([0.6, 0.1, 0.3], 0.5, (B, 3)), -1, 1))
        out.append(v.step_wait())
        eqs.append(_copy(v.core.old_eq if old else v.core.eq))
    return out, eqs


def _copy(eq):
    """A snapshot (the old core's reset wrote into its last step's equilibrium)."""
    return Equilibrium(**{f.name: np.array(getattr(eq, f.name)) for f in fields(Equilibrium)})


@pytest.mark.parametrize(('task', 'B', 'randomised'), [('one_obstacle', 64, True),
                                                        ('two_obstacles', 8, True),
                                                        ('one_obstacle', 8, False)])
def test_rollout_matches_the_solve_batch_step(task, B, randomised):
    steps = 130     # past the 100-step episodes: truncations as well as collisions
    new, new_eq = _rollout(False, task, B, steps, randomised)
    old, old_eq = _rollout(True, task, B, steps, randomised)
    np.testing.assert_allclose(new[0], old[0], rtol=0, atol=1e-12)
    n_coll, n_done = assert_same_steps(new[1:], old[1:])
    for e1, e0 in zip(new_eq, old_eq):
        for f in fields(Equilibrium):
            x, y = np.asarray(getattr(e1, f.name)), np.asarray(getattr(e0, f.name))
            assert x.shape == y.shape and x.dtype == y.dtype, f.name
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-12, err_msg=f.name)
    assert n_done > B           # truncations and, with the wall, collisions were compared
    assert n_coll > 0 or task == 'one_obstacle' and not randomised


def test_eq_is_a_snapshot_and_can_be_set():
    """``core.eq`` does not change under a later step; assigning one continues from it."""
    model = ForwardModel(5)
    core = ReachCore(load_task('one_obstacle'), 2, model=model)
    core.reset()
    core.step(np.full((2, 3), 0.8))
    snap = core.eq
    tip = snap.tip_position.copy()
    core.step(np.full((2, 3), 0.8))
    np.testing.assert_array_equal(snap.tip_position, tip)
    assert not np.allclose(core.eq.tip_position, tip)
    core.eq = snap          # back to the earlier equilibria: the same next step again
    d_cmd = core.d_cmd.copy()
    core.d_cmd = snap.command.copy()
    core.step(np.full((2, 3), 0.8))
    np.testing.assert_allclose(core.d_cmd, d_cmd)
    ref = model.solve_batch(d_cmd, core.stiffness, start=snap)
    np.testing.assert_array_equal(core.eq.tip_position, ref.tip_position)


def test_observation_rows_with_a_plan_hint():
    """``observation(idx)`` is ``observation()[idx]``, the relative plan hint included."""
    rng = np.random.default_rng(0)
    lib = GoalLibrary(goal=rng.uniform(-60, -40, (10, 3)), stiffness=rng.uniform(0.5, 2, (10, 15)),
                      hint=rng.uniform(0, 170, (10, 6)), task='reach')
    v = OrigamiReachVecEnv(6, 'reach')
    v.set_goal_sampler(lib, seed=1)
    v.reset()
    v.step_async(rng.uniform(-1, 1, (6, 3)))
    v.step_wait()
    idx = np.array([4, 1])
    np.testing.assert_array_equal(v.core.observation(idx), v.core.observation()[idx])


def test_bad_input_is_refused():
    w = WarmBatch(2, 5)
    m = ForwardModel(5)
    w.load(np.arange(2), m.solve_batch(np.zeros((2, 3)), np.ones((2, 15))))
    with pytest.raises(ValueError, match='finite'):
        w.solve(m, np.array([[1.0, 0, 0], [np.nan, 0, 0]]), np.ones((2, 15)))
    with pytest.raises(ValueError, match='force_limit'):
        w.solve(m, np.ones((2, 3)), np.ones((2, 15)), force_limit=np.array([0.1, -1.0]),
                kappa=np.ones(2))
