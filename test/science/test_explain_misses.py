"""robustness.best_commands / explain_misses: what any command does on the arm it ran on."""
from __future__ import annotations

import numpy as np
import pytest

from origami_ros.coopt.checkpoint import load_policy
from origami_ros.design.rollout import _core_for
from origami_ros.envs.collision import min_clearance
from origami_ros.envs.randomisation import Randomisation
from origami_ros.envs.tasks import load_task
from origami_ros.evaluation.robustness import (
    LEVELS,
    MISS_CAUSES,
    best_commands,
    held_out_plans,
    robustness,
)
from origami_ros.locate import default_checkpoint
from origami_ros.model import ForwardModel


class _Plan:
    def __init__(self, goal, S):
        self.goal_mm, self.stiffness = np.asarray(goal, float), np.asarray(S, float)
        self.tendon_path = np.zeros((1, 3))


def _arm(task, S, seed=3):
    return _core_for([_Plan(np.zeros(3), S)], load_task(task), hint=False,
                     randomisation=Randomisation(stiffness_abs=0.05), seed=seed)


def _true(core, d):
    """The true arm 0 of ``core`` at command ``d`` (mm), solved here."""
    return core.physics.solve_batch(np.clip(np.asarray(d, float) + core.tendon_offset[0], 0, 170)
                                    [None], core.true_stiffness[:1],
                                    force_limit=core.force_limit[:1], kappa=core.kappa[:1])


def test_a_point_the_true_arm_reaches_is_found_and_a_far_one_is_not():
    S = np.full(15, 0.8)
    core = _arm('reach', S)
    d_true = np.array([40.0, 10.0, 25.0])
    core.goal[0] = _true(core, d_true).tip_position[0]      # the drawn arm reaches it
    assert best_commands(core, 0, [np.full(3, 85.0)], None)[0] < 0.1
    # 100 mm above the straight arm's tip: out of any tendon's reach
    core.goal[0] = ForwardModel(n_modules=5).straight(S).tip_position + [0.0, 0.0, 100.0]
    assert best_commands(core, 0, [np.full(3, 85.0), d_true], None)[0] > 50.0


def test_with_a_margin_only_commands_that_keep_it_count():
    spec = load_task('one_obstacle')
    core = _arm('one_obstacle', np.full(15, 0.6))

    def clearance(d):
        return float(min_clearance(_true(core, d).plate_poses, spec.obstacles)[0])
    # a tip the true arm reaches 2.2 mm clear of the wall: found with the 0.5 mm margin too
    d_clear = np.array([103.1, 124.0, 92.4])
    assert clearance(d_clear) > 2.0
    core.goal[0] = _true(core, d_clear).tip_position[0]
    dist, clr, _ = best_commands(core, 0, [d_clear + [8.0, -8.0, 8.0]], 0.5)
    assert dist < 0.1 and clr >= 0.5
    # a tip it reaches only 0.15 mm clear: found without the margin, missed with it, and what
    # is reported is what the true arm does at the command returned
    d_near = np.array([12.8, 93.7, 32.6])
    assert 0.0 < clearance(d_near) < 0.5
    core.goal[0] = _true(core, d_near).tip_position[0]
    start = [d_near + [5.0, 5.0, 5.0]]
    assert best_commands(core, 0, start, None)[0] < 0.1
    dist, clr, cmd = best_commands(core, 0, start, 0.5)
    assert dist > 0.1 and clr >= 0.5
    assert abs(np.linalg.norm(_true(core, cmd).tip_position[0] - core.goal[0]) - dist) < 0.05
    assert abs(clearance(cmd) - clr) < 0.05


def test_explained_misses_add_up_and_an_unreachable_goal_is_out_of_reach():
    policy = load_policy(default_checkpoint('reach', 'any_goal'))
    plans = held_out_plans('reach', 2)
    # the first goal moved 100 mm beyond the straight arm: the episode must miss, and no
    # command on any arm reaches it
    plans[0].goal_mm = plans[0].goal_mm + [0.0, 0.0, 300.0]
    rows = robustness(policy, seed=0, plans=plans, arm_draws=2, explain=('±0.05 abs',))
    row = next(r for r in rows if r['level'] == '±0.05 abs')
    assert all('misses' not in r for r in rows if r['level'] != '±0.05 abs')
    n_miss = round(row['episodes'] * (1.0 - row['success_rate']))
    assert len(row['misses']) == n_miss == sum(row['misses_by_cause'].values())
    assert set(row['misses_by_cause']) == set(MISS_CAUSES)
    far = [m for m in row['misses'] if m['goal'] == 0]
    assert sorted(m['draw'] for m in far) == [0, 1]
    assert all(m['cause'] == 'out of reach' and m['best_any_mm'] > 100.0 for m in far)
    with pytest.raises(ValueError, match='unknown levels'):
        robustness(policy, plans=plans, explain=('±0.07 abs',))
    assert '±0.05 abs' in [lv[0] for lv in LEVELS]
