"""The env's compiled collision path against the numpy reference it replaced (issue 25).

``arm_kernels.arm_collisions`` must give ``collision.in_collision``'s answer at every clearance
(and the unpruned distance matrix's) from ``arm_segments``' segments, bit for bit, and a
seeded training rollout of ``ReachCore`` (randomised arms, safety margin) the same rewards,
terminations, observations and infos as the old step, whose collision code and VecEnv
``step_wait`` are kept here as the reference.
"""
import numpy as np
import pytest
from reference_vec_env import OldStepVecEnv, assert_same_steps

import origami_ros.coopt.warm_start as ws
import origami_ros.envs.arm_kernels as ak
import origami_ros.envs.core as core_mod
from origami_ros.envs.arm_kernels import BoxSet, arm_collisions
from origami_ros.envs.boxes import Box
from origami_ros.envs.collision import (
    ArmGeometry,
    arm_obstacle_distance,
    arm_segments,
    in_collision,
)
from origami_ros.envs.randomisation import Randomisation
from origami_ros.envs.segment_kernels import arm_segments_exact
from origami_ros.envs.tasks import load_task
from origami_ros.envs.vec_env import OrigamiReachVecEnv
from origami_ros.model import ForwardModel

# a task wall, a turned box, a thin plate just above the tips (z 182-187 mm) and one far away
BOXES = [Box((-25.0, 0.0, 25.0), (0.0, 60.0, 50.0)),
         Box((30.0, 10.0, 90.0), (14.0, 30.0, 40.0), yaw_deg=30.0),
         Box((0.0, 0.0, 192.0), (80.0, 80.0, 0.0)),
         Box((500.0, 0.0, 0.0), (1.0, 1.0, 1.0))]


@pytest.fixture(scope='module')
def poses():
    """Plate poses of 5-module arms bent every way (solved), with a batch axis of 2 x 60."""
    rng = np.random.default_rng(3)
    m = ForwardModel(n_modules=5)
    D = rng.uniform(0.0, 12.0, (120, 3))
    S = rng.uniform(0.4, 2.5, (120, 15))
    return m.solve_batch(D, S).plate_poses.reshape(2, 60, 6, 4, 4)


def test_collisions_check_the_reference_segments_bit_for_bit(poses, monkeypatch):
    """The segments ``arm_collisions`` checks are numpy's ``arm_segments``, every bit."""
    g = ArmGeometry(r=15.0, plate_thickness=2.0, protrusion=1.5, outline_margin=4.0)
    seen = []

    def spy(*a, **kw):
        seen.append(arm_segments_exact(*a, **kw))
        return seen[-1]

    monkeypatch.setattr(ak, 'arm_segments_exact', spy)
    for geom in (None, g):
        seen.clear()
        got = arm_collisions(poses, BOXES, (1.0, 3.0), geom)
        assert len(seen) == 1 and got.shape == (2, 60, 2)
        for w, x in zip(arm_segments(poses, geom), seen[0]):
            assert x.shape == w.shape == (2, 60, 6 * 5 + 3 * 6, 3)
            np.testing.assert_array_equal(x, w)
        for c, cl in enumerate((1.0, 3.0)):
            np.testing.assert_array_equal(
                got[..., c], in_collision(poses, BOXES, clearance=cl, geometry=geom))


@pytest.mark.parametrize('clearances', [(1.0,), (1.0, 3.0), (3.0, 1.0, 12.0, 40.0)])
def test_collisions_match_in_collision_and_the_distance_matrix(poses, clearances):
    got = arm_collisions(poses, BOXES, clearances)
    assert got.shape == (2, 60, len(clearances)) and got.dtype == bool
    dmin = arm_obstacle_distance(poses, BOXES).min(axis=(-2, -1))   # no prefilter at all
    for c, cl in enumerate(clearances):
        np.testing.assert_array_equal(got[..., c], in_collision(poses, BOXES, clearance=cl))
        np.testing.assert_array_equal(got[..., c], dmin < cl)
    # not trivial: at every clearance some arms collide, and not all arms at every clearance
    assert np.all(got.any(axis=(0, 1))) and not np.all(got)


def test_collisions_edge_cases(poses):
    T = poses[0]
    assert arm_collisions(T, [], (1.0, 3.0)).shape == (60, 2)
    assert not arm_collisions(T, [], (1.0, 3.0)).any()
    prepared = BoxSet(BOXES)
    np.testing.assert_array_equal(arm_collisions(T, prepared, 5.0),
                                  arm_collisions(T, BOXES, [5.0]))
    with pytest.raises(ValueError, match='plate_poses'):
        arm_collisions(np.zeros((3, 1, 4, 4)), BOXES, 1.0)
    with pytest.raises(ValueError, match='clearances'):
        arm_collisions(T, BOXES, [np.nan])


def _old_step_collisions(plate_poses, boxes, clearances):
    """The step's collision code before the kernel: one numpy ``in_collision`` per clearance."""
    return np.stack([in_collision(plate_poses, boxes.rows, clearance=c) for c in clearances],
                    axis=-1)


_OldVecEnv = OldStepVecEnv     # the step before the batched info building: the reference


def _rollout(monkeypatch, old: bool, task: str, steps: int):
    with monkeypatch.context() as mp:
        if old:
            mp.setattr(core_mod, 'arm_collisions', _old_step_collisions)
        cfg = {'enabled': True, 'stiffness_abs': 0.05, 'stiffness_rel': 0.1,
               'force_limit_rel': 0.05, 'kappa_rel': 0.05, 'tendon_offset_mm': 0.5}
        cls = _OldVecEnv if old else OrigamiReachVecEnv
        v = cls(16, task, randomisation=Randomisation.from_config(cfg), seed=7,
                safety_margin_mm=3.0, safety_cost=1.0)
        rng = np.random.default_rng(11)
        v.set_designs(rng.uniform(0.4, 2.5, (16, 15)))
        out = [v.reset()]
        for _ in range(steps):
            # pushes toward the wall: the rollout has collisions and safety-margin costs
            a = np.clip(rng.normal([0.6, 0.1, 0.3], 0.5, (16, 3)), -1, 1)
            v.step_async(a)
            out.append(v.step_wait())
        return out


@pytest.mark.parametrize('task', ['one_obstacle', 'two_obstacles'])
def test_seeded_rollout_matches_the_old_step(monkeypatch, task):
    assert load_task(task).obstacles
    new = _rollout(monkeypatch, False, task, 60)
    old = _rollout(monkeypatch, True, task, 60)
    np.testing.assert_allclose(new[0], old[0], rtol=0, atol=1e-12)
    n_coll, n_done = assert_same_steps(new[1:], old[1:])
    assert n_coll > 0 and n_done > 0     # the comparison covered collisions and resets


def test_warm_start_scores_match_the_numpy_check(monkeypatch):
    """coopt_mb's design search scores paths with the kernel: same scores as with in_collision."""
    task = load_task('one_obstacle')
    fm = ForwardModel(n_modules=5)
    rng = np.random.default_rng(5)
    S = rng.uniform(0.4, 2.5, (64, 15))
    D = rng.uniform(0.0, task.d_max_mm, (64, 3))
    new = ws.score_pairs(fm, task, S, D, margin_mm=3.0, waypoints=2)
    monkeypatch.setattr(ws, 'arm_collisions', _old_step_collisions)
    old = ws.score_pairs(fm, task, S, D, margin_mm=3.0, waypoints=2)
    np.testing.assert_array_equal(new[0], old[0])
    np.testing.assert_array_equal(new[1], old[1])
    assert 0 < np.sum(new[0] >= 100.0) < 64     # some paths blocked, some clear
