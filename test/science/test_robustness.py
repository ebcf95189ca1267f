"""origami-eval --robustness: levels, agreement with the exact evaluation, outputs."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from origami_ros.cli.evaluate import main
from origami_ros.coopt.checkpoint import load_policy
from origami_ros.design.rollout import run_policy
from origami_ros.envs.tasks import load_task
from origami_ros.evaluation.robustness import (
    ARM_DRAW_SEED_STRIDE,
    LEVELS,
    held_out_plans,
    largest_tolerated_abs_error,
    robustness,
)
from origami_ros.evaluation.rollout import run_episode

CKPT = Path(__file__).resolve().parents[2] / 'checkpoints' / 'one_obstacle' / 'coopt'
ANY_GOAL = Path(__file__).resolve().parents[2] / 'checkpoints' / 'reach' / 'any_goal'


def test_largest_tolerated_error_stops_at_the_first_failure():
    rows = [{'kind': 'abs', 'size': s, 'success_rate': r} for s, r in
            ((0.02, 1.0), (0.05, 0.96), (0.10, 0.90), (0.15, 1.0))]
    assert largest_tolerated_abs_error(rows) == 0.05
    assert largest_tolerated_abs_error(rows, threshold=0.99) == 0.02
    assert largest_tolerated_abs_error([{'kind': 'abs', 'size': 0.02, 'success_rate': 0.5}]) == 0.0


def test_robustness_cli_on_the_shipped_checkpoint(tmp_path):
    assert main(['--robustness', str(CKPT), '--episodes', '4', '--out', str(tmp_path)]) == 0
    res = json.loads((tmp_path / 'robustness.json').read_text())
    rows = res[str(CKPT)]
    assert [r['level'] for r in rows] == [lv[0] for lv in LEVELS]
    # the exact level is the ordinary deterministic evaluation
    ep = run_episode(load_policy(CKPT)).summary()
    assert rows[0]['success_rate'] == float(ep['success'])
    assert abs(rows[0]['final_distance_median_mm'] - ep['final_distance_mm']) < 1e-9
    for r in rows[1:]:
        assert r['episodes'] == 4 and 0.0 <= r['success_rate'] <= 1.0
    assert (tmp_path / 'robustness.png').stat().st_size > 1000
    assert '±0.05 abs' in (tmp_path / 'robustness.md').read_text()


def test_any_goal_arm_draws_are_seeded_draws_of_the_same_plans():
    """arm_draws=2 is draw 0 (the single-draw evaluation) and draw 1 (seed + 100) together."""
    policy = load_policy(ANY_GOAL)
    plans = held_out_plans('reach', 2)
    assert len(plans) == 2
    two = robustness(policy, seed=0, plans=plans, arm_draws=2)
    first = robustness(policy, seed=0, plans=plans)
    second = robustness(policy, seed=ARM_DRAW_SEED_STRIDE, plans=plans)
    assert two[0]['episodes'] == 2 and two[0] == first[0]           # exact: once
    for r2, r0, r1 in zip(two[1:], first[1:], second[1:]):
        assert r2['episodes'] == 4
        assert r2['success_rate'] == (r0['success_rate'] + r1['success_rate']) / 2
        assert r2['collision_rate'] == (r0['collision_rate'] + r1['collision_rate']) / 2
    with pytest.raises(ValueError, match='arm_draws'):
        robustness(policy, plans=plans, arm_draws=0)


def test_any_goal_success_is_split_by_the_planners_rating():
    """The rated-robust / fragile split counts each goal's episodes in its own group."""
    policy = load_policy(ANY_GOAL)
    spec = load_task('reach')
    plans = held_out_plans('reach', 3)
    # rate the first goal fragile by hand (the reach goals are all rated robust)
    plans[0].stats['scenario_score'] = 0.5
    assert [p.rated_robust for p in plans] == [False, True, True]
    rows = robustness(policy, seed=0, plans=plans, arm_draws=2)
    names = [lv[0] for lv in LEVELS]
    for label in ('exact', '±0.05 abs', '±10 %'):
        i = names.index(label)
        r = rows[i]
        rnd = LEVELS[i][3]
        ok = np.array([run_policy(policy, plans, spec, randomisation=rnd,
                                  seed=i + ARM_DRAW_SEED_STRIDE * k)['success']
                       for k in range(1 if rnd is None else 2)])      # (draws, goals)
        assert r['rated_robust_episodes'] == 2 * len(ok)
        assert r['success_rate_rated_fragile'] == pytest.approx(ok[:, 0].mean())
        assert r['success_rate_rated_robust'] == pytest.approx(ok[:, 1:].mean())
        assert r['success_rate'] == pytest.approx(ok.mean())


def test_robustness_cli_explains_misses_of_an_any_goal_checkpoint(tmp_path):
    assert main(['--robustness', str(ANY_GOAL), '--goals', '2', '--episodes', '2',
                 '--explain-misses', '±0.05 abs', '--out', str(tmp_path)]) == 0
    res = json.loads((tmp_path / 'robustness.json').read_text())
    guarded = next(r for r in res[f'{ANY_GOAL} + guard'] if r['level'] == '±0.05 abs')
    assert sum(guarded['misses_by_cause'].values()) == len(guarded['misses'])
    assert all('misses_by_cause' not in r for r in res[str(ANY_GOAL)])   # the guarded run only
    md = (tmp_path / 'robustness.md').read_text()
    assert f'{ANY_GOAL} + guard, ±0.05 abs: {len(guarded["misses"])} misses in 2 episodes' in md
    assert 'goals rated robust' in md
