"""tools/miss_analysis.py: the commands-only search on a drawn arm finds what the arm can do."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from origami_ros.design.rollout import _core_for
from origami_ros.envs.collision import min_clearance
from origami_ros.envs.randomisation import Randomisation
from origami_ros.envs.tasks import load_task
from origami_ros.model import ForwardModel

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'tools'))
from miss_analysis import best_commands  # tools/ is not a package


class _Plan:
    def __init__(self, goal, S):
        self.goal_mm, self.stiffness = np.asarray(goal, float), np.asarray(S, float)
        self.tendon_path = np.zeros((1, 3))


def _arm(task, goal, S, seed=3):
    spec = load_task(task)
    return _core_for([_Plan(goal, S)], spec, hint=False,
                     randomisation=Randomisation(stiffness_abs=0.05), seed=seed)


def test_a_point_the_true_arm_reaches_is_found_and_a_far_one_is_not():
    S = np.full(15, 0.8)
    core = _arm('reach', np.zeros(3), S)
    # a goal the drawn (true) arm itself reaches with some command: the search must find it
    d_true = np.array([40.0, 10.0, 25.0])
    eq = core.physics.solve_batch(np.clip(d_true + core.tendon_offset[0], 0, 170)[None],
                                  core.true_stiffness[:1], force_limit=core.force_limit[:1],
                                  kappa=core.kappa[:1])
    core.goal[0] = eq.tip_position[0]
    dist, _, cmd = best_commands(core, 0, [np.full(3, 85.0)], None)
    assert dist < 0.1
    # 100 mm above the straight arm's tip: out of any tendon's reach
    core.goal[0] = ForwardModel(n_modules=5).straight(S).tip_position + [0.0, 0.0, 100.0]
    assert best_commands(core, 0, [np.full(3, 85.0), d_true], None)[0] > 50.0


def _true_tip(core, d):
    eq = core.physics.solve_batch(np.clip(np.asarray(d, float) + core.tendon_offset[0], 0, 170)
                                  [None], core.true_stiffness[:1],
                                  force_limit=core.force_limit[:1], kappa=core.kappa[:1])
    return eq


def test_with_a_margin_only_commands_that_keep_it_count():
    spec = load_task('one_obstacle')
    core = _arm('one_obstacle', np.zeros(3), np.full(15, 0.6))

    def clearance(d):
        return float(min_clearance(_true_tip(core, d).plate_poses, spec.obstacles)[0])
    # a tip the true arm reaches 2.2 mm clear of the wall: found with the 0.5 mm margin too
    d_clear = np.array([103.1, 124.0, 92.4])
    assert clearance(d_clear) > 2.0
    core.goal[0] = _true_tip(core, d_clear).tip_position[0]
    dist, clr, _ = best_commands(core, 0, [d_clear + [8.0, -8.0, 8.0]], 0.5)
    assert dist < 0.1 and clr >= 0.5
    # a tip it reaches only 0.15 mm clear: found without the margin, missed with it, and what
    # is reported is what the true arm does at the command returned
    d_near = np.array([12.8, 93.7, 32.6])
    assert 0.0 < clearance(d_near) < 0.5
    core.goal[0] = _true_tip(core, d_near).tip_position[0]
    start = [d_near + [5.0, 5.0, 5.0]]
    assert best_commands(core, 0, start, None)[0] < 0.1
    dist, clr, cmd = best_commands(core, 0, start, 0.5)
    assert dist > 0.1 and clr >= 0.5
    assert abs(np.linalg.norm(_true_tip(core, cmd).tip_position[0] - core.goal[0]) - dist) < 0.05
    assert abs(clearance(cmd) - clr) < 0.05
