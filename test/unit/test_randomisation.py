"""Domain randomisation: the physics sees the error, the observation does not; seeded; off-able."""
from __future__ import annotations

import numpy as np
import pytest

from origami_ros.envs import load_task
from origami_ros.envs.collision import min_clearance
from origami_ros.envs.core import ReachCore
from origami_ros.envs.randomisation import Randomisation
from origami_ros.envs.vec_env import OrigamiReachVecEnv
from origami_ros.model import ForwardModel

S_NOM = np.array([1.2, 0.9, 1.6] * 5)
DR = Randomisation(stiffness_abs=0.05, stiffness_rel=0.1, force_limit_rel=0.05, kappa_rel=0.05,
                   tendon_offset_mm=0.5)


def _core(B=4, rnd=DR, seed=3, task='one_obstacle'):
    core = ReachCore(load_task(task), B, randomisation=rnd, seed=seed)
    core.set_stiffness(np.tile(S_NOM, (B, 1)))
    core.reset()
    return core


def test_draws_within_the_configured_bounds():
    core = _core(B=64)
    lo = S_NOM * (1 - DR.stiffness_rel) - DR.stiffness_abs
    hi = S_NOM * (1 + DR.stiffness_rel) + DR.stiffness_abs
    assert np.all((core.true_stiffness >= lo) & (core.true_stiffness <= hi))
    assert np.ptp(core.true_stiffness, axis=0).min() > 0.05       # they do vary per arm
    p = core.model.params
    assert np.all(np.abs(core.force_limit / p.force_limit - 1) <= DR.force_limit_rel)
    assert np.all(np.abs(core.kappa / p.kappa - 1) <= DR.kappa_rel)
    assert np.all(np.abs(core.tendon_offset) <= DR.tendon_offset_mm)


def test_physics_sees_the_error_and_the_observation_does_not():
    core = _core(B=3)
    a = np.array([[1.0, 0.2, 0.6], [0.4, 1.0, 0.0], [0.8, 0.8, 0.8]])
    for _ in range(4):
        core.step(a)
    obs = core.observation()
    # the observation carries the nominal design and the commanded displacements
    np.testing.assert_allclose(obs[:, 3:18], np.tile(S_NOM, (3, 1)), rtol=1e-6)
    np.testing.assert_allclose(obs[:, :3], 4 * 5.0 * a, rtol=1e-6)
    for i in range(3):
        # independent reference: a model built with this arm's force limit and kappa, solved on
        # the true stiffness at the offset displacement along the same path of commands
        ref = ForwardModel(5, force_limit=core.force_limit[i], kappa=core.kappa[i], s_min=0.05,
                           s_max=5.0)
        eq = None
        for k in range(1, 5):
            d = np.clip(k * 5.0 * a[i] + core.tendon_offset[i], 0.0, 170.0)
            eq = ref.solve(d, core.true_stiffness[i], start=eq)
        np.testing.assert_allclose(core.eq.tip_position[i], eq.tip_position, atol=1e-6)
        # the measured part of the observation (chords, tip) is the true arm's
        np.testing.assert_allclose(obs[i, -3:], eq.tip_position, atol=1e-4)
        nominal = ForwardModel(5).solve(4 * 5.0 * a[i], S_NOM)
        assert np.linalg.norm(nominal.tip_position - eq.tip_position) > 0.05


def test_seeded_and_reproducible():
    a, b, c = _core(seed=7), _core(seed=7), _core(seed=8)
    np.testing.assert_array_equal(a.true_stiffness, b.true_stiffness)
    np.testing.assert_array_equal(a.tendon_offset, b.tendon_offset)
    assert not np.allclose(a.true_stiffness, c.true_stiffness)
    # a new episode draws a new arm
    before = a.true_stiffness.copy()
    a.reset([1])
    np.testing.assert_array_equal(a.true_stiffness[0], before[0])
    assert not np.allclose(a.true_stiffness[1], before[1])
    # the VecEnv's seed() re-seeds the draws
    v1 = OrigamiReachVecEnv(2, 'one_obstacle', stiffness=S_NOM, randomisation=DR)
    v2 = OrigamiReachVecEnv(2, 'one_obstacle', stiffness=S_NOM, randomisation=DR)
    v1.seed(5)
    v2.seed(5)
    v1.reset()
    v2.reset()
    np.testing.assert_array_equal(v1.core.true_stiffness, v2.core.true_stiffness)


def test_switched_off_by_configuration():
    assert Randomisation.from_config({'enabled': False, 'stiffness_abs': 0.05}) is None
    assert Randomisation.from_config(None) is None
    assert Randomisation.from_config({'stiffness_rel': 0.1}) == Randomisation(stiffness_rel=0.1)
    with pytest.raises(ValueError, match='unknown keys'):
        Randomisation.from_config({'stiffnes_rel': 0.1})
    with pytest.raises(ValueError, match='stiffness_abs'):
        Randomisation(stiffness_abs=-1.0)
    core = _core(B=2, rnd=Randomisation.from_config({'enabled': False, 'stiffness_rel': 0.2}))
    core.step(np.ones((2, 3)))
    ref = ForwardModel(5).solve(np.full(3, 5.0), S_NOM)
    np.testing.assert_allclose(core.eq.tip_position[0], ref.tip_position, atol=1e-9)
    np.testing.assert_array_equal(core.true_stiffness, core.stiffness)


def test_safety_margin_costs_near_obstacle_steps_only():
    """A soft arm folding into the wall at x = -25: every step closer than the margin costs."""
    task = load_task('one_obstacle')
    plain = ReachCore(task, 1)
    safe = ReachCore(task, 1, safety_margin_mm=4.0, safety_cost=2.0)
    for c in (plain, safe):
        c.set_stiffness(np.full((1, 15), 0.5))
        c.reset()
    seen_close = False
    for _ in range(100):
        r0, term, _, info = plain.step(np.array([[0.0, 1.0, 0.0]]))
        r1, _, _, _ = safe.step(np.array([[0.0, 1.0, 0.0]]))
        margin = min_clearance(plain.eq.plate_poses, task.obstacles)[0]   # distance - 1 mm
        close = (margin < 3.0) and not info['collision'][0]
        seen_close |= close
        assert r1[0] == pytest.approx(r0[0] - (2.0 if close else 0.0))
        if term[0]:
            break
    assert seen_close and info['collision'][0]
