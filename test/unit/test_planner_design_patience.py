"""The design search stops after ``design_search_patience`` generations without a better score.

The rule (issue 25, planner, sixth pass): a generation counts as better only when one of its
candidates scores above both the plan's own score and every earlier candidate's; after
``design_search_patience`` generations in a row that are not, the search ends (0: never, only
the budget, the deadline or a perfect score). The polish and the scoring are replaced by
stubs with a scripted best score per generation, so the number of generations the search runs
is known in advance and the budget never decides it.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

import origami_ros.design.design_search as ds
from origami_ros.design.search import GoalSearch
from origami_ros.design.settings import SETTINGS
from origami_ros.design.tendon_paths import waypoint_path
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel


@pytest.fixture(scope='module')
def fm():
    return ForwardModel(5)


def _run(fm, monkeypatch, per_gen, patience, plan_score=0.25, budget_s=60.0):
    """Generations the design search runs when generation g's best candidate scores per_gen[g]."""
    spec = load_task('reach')
    goal = np.array([-50.0, 0.0, 50.0])
    search = GoalSearch(goal, spec, fm, time.perf_counter() + 600.0)
    S0 = np.full(fm.n_stiffness, 1.0)
    search.best = (0.1, S0, waypoint_path(np.array([10.0, 0.0, 0.0])), goal, np.inf, 'robust')
    search.scenario_score = plan_score
    gens = []

    rng = np.random.default_rng(0)

    def refine(self, S, D, method, **kw):
        gens.append(len(gens))
        # candidate 0 "reaches" the goal and is scored; the others, 5-50 mm off, are ranked
        # by their distance (so CMA-ES never sees a flat fitness and goes on)
        return S, D, np.concatenate([[0.0], rng.uniform(5.0, 50.0, len(S) - 1)])

    def scores(model, S, D, goal, spec, seed, n=None, **kw):
        g = gens[-1]
        assert len(S) == 1                       # only the candidate that reached the goal
        return np.array([per_gen[g] if g < len(per_gen) else 0.0])

    monkeypatch.setattr(ds.GoalSearch, 'refine', refine)
    monkeypatch.setattr(ds, 'scenario_scores', scores)
    st = dataclasses.replace(SETTINGS, design_search_patience=patience)
    ds.design_search(search, 0, 8, budget_s, time.perf_counter() + 600.0, st)
    return len(gens)


def test_shipped_patience_is_on():
    assert SETTINGS.design_search_patience > 0


def test_stops_after_patience_generations_without_a_better_score(fm, monkeypatch):
    # plan 0.25: 0.0 and 0.25 are no better than the plan, the second 0.5 none better than
    # the first; only generation 2 is better, so generations 3..5 are the 3 without
    assert _run(fm, monkeypatch, [0.0, 0.25, 0.5, 0.5, 0.25, 0.0, 0.875], patience=3) == 6


def test_a_better_score_restarts_the_count(fm, monkeypatch):
    # better at generations 1, 3 and 5; then 2 without: it runs 8 generations
    assert _run(fm, monkeypatch, [0.0, 0.375, 0.0, 0.5, 0.0, 0.625, 0.0, 0.0, 0.75],
                patience=2) == 8


def test_a_plan_never_beaten_stops_after_patience(fm, monkeypatch):
    # a fragile plan scoring 0.0 whose candidates all score 0.0 (the bench's goal 7)
    assert _run(fm, monkeypatch, [0.0] * 40, patience=5, plan_score=0.0) == 5


def test_patience_zero_leaves_it_to_the_budget(fm, monkeypatch):
    t0 = time.process_time()
    n = _run(fm, monkeypatch, [0.0] * 10_000, patience=0, plan_score=0.0, budget_s=0.3)
    assert n > 5 and time.process_time() - t0 < 5.0
