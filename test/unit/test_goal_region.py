"""goal_region in config/tasks.yaml, loaded by origami_ros.envs.tasks."""
from __future__ import annotations

import numpy as np
import pytest

from origami_ros.envs.tasks import _goal_region, load_task


@pytest.mark.parametrize('name', ['reach', 'one_obstacle', 'two_obstacles'])
def test_goal_region_is_the_issue_box(name):
    region = load_task(name).goal_region
    np.testing.assert_array_equal(region.lo, [-70.0, -20.0, 30.0])
    np.testing.assert_array_equal(region.hi, [-30.0, 20.0, 70.0])
    assert region.contains(load_task(name).goal)   # the paper's goal lies inside
    assert not region.contains([0.0, 0.0, 189.0])  # the straight arm's tip does not


def test_sample_stays_in_box_and_is_seeded():
    region = load_task('reach').goal_region
    a = region.sample(np.random.default_rng(3), 500)
    b = region.sample(np.random.default_rng(3), 500)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (500, 3)
    assert all(region.contains(g) for g in a)
    # uniform: every axis spans most of its range
    assert np.all(a.max(0) - a.min(0) > 0.9 * (region.hi - region.lo))


@pytest.mark.parametrize('bad', [{'x': [0, 1], 'y': [0, 1]},
                                 {'x': [1, 0], 'y': [0, 1], 'z': [0, 1]},
                                 {'x': ['a', 1], 'y': [0, 1], 'z': [0, 1]}])
def test_bad_region_names_the_task(bad):
    with pytest.raises(ValueError, match='reach'):
        _goal_region(bad, 'reach')
