"""``GoalSearch.refine`` keeps a rejected candidate's tip Jacobian (issue 25, fifth pass).

A Levenberg-Marquardt step that is rejected leaves the candidate's equilibrium as it was, so
its Jacobian is the same; ``refine`` evaluates it again only after an accepted step. The
refinement must be bit for bit the one that evaluates every Jacobian every iteration, with
fewer Jacobians: a library refine (S and D move) and a design search's polish (D only).
"""
from __future__ import annotations

import time

import numpy as np
import pytest

import origami_ros.design.search as search_mod
from origami_ros.design import load_library
from origami_ros.design.search import GoalSearch
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel


@pytest.fixture(scope='module')
def fm():
    return ForwardModel(5)


def _run(fm, monkeypatch, reuse, S, D, goal, spec, free_s):
    calls = []
    real = search_mod.tip_jacobian

    def counted(model, eq):
        calls.append(1)
        return real(model, eq)

    monkeypatch.setattr(search_mod, 'tip_jacobian', counted)
    s = GoalSearch(goal, spec, fm, time.perf_counter() + 600.0, 0.5)
    s.need = len(S)
    out = s.refine(S, D, 'test', free_s=free_s, reuse_jacobians=reuse)
    return out, s.n_sims, len(calls), s.refined


@pytest.mark.parametrize('free_s', [True, False])
def test_kept_jacobians_give_the_same_refinement(fm, monkeypatch, free_s):
    spec = load_task('two_obstacles')
    goal = spec.goal_region.sample(np.random.default_rng(100), 12)[3]
    lib = load_library('two_obstacles', 5)
    idx = lib.nearest(goal, 6)
    S, D = lib.stiffness[idx], lib.displacement[idx]
    if not free_s:                 # the design search's polish: other designs, D from one plan
        rng = np.random.default_rng(0)
        S = np.clip(S[0] * (1.0 + rng.uniform(-0.2, 0.2, S.shape)), lib.stiffness.min(),
                    lib.stiffness.max())
        D = np.repeat(D[:1], len(S), axis=0)
    new, n_new, j_new, ref_new = _run(fm, monkeypatch, True, S, D, goal, spec, free_s)
    old, n_old, j_old, ref_old = _run(fm, monkeypatch, False, S, D, goal, spec, free_s)
    for a, b in zip(new, old):
        np.testing.assert_array_equal(a, b)
    assert n_new == n_old
    np.testing.assert_array_equal(ref_new[0].tip_position, ref_old[0].tip_position)
    np.testing.assert_array_equal(ref_new[1], ref_old[1])
    assert j_new < j_old           # some steps were rejected, and their Jacobians kept
