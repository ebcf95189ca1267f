"""config/planner.yaml is read into PlannerSettings; a wrong key or value is refused by name."""
from __future__ import annotations

import pytest

from origami_ros.design.settings import PlannerSettings, load_planner_settings
from origami_ros.locate import load_config


def test_shipped_file_sets_every_field():
    """Every field is in the file (nothing silently falls back to a code default)."""
    cfg = load_config('planner')
    assert set(cfg) == set(PlannerSettings.__dataclass_fields__)
    s = load_planner_settings()
    assert s.scenario_good == cfg['scenario_good'] and s.robust_starts == cfg['robust_starts']
    assert isinstance(s.robust_starts, int) and isinstance(s.time_limit_s, float)


def test_given_values_replace_the_files():
    cfg = load_config('planner')
    s = load_planner_settings({'n_starts': cfg['n_starts'] + 1})
    assert s.n_starts == cfg['n_starts'] + 1 and s.robust_iter == cfg['robust_iter']


@pytest.mark.parametrize('values, word', [({'scenario_goood': 0.5}, 'scenario_goood'),
                                          ({'robust_starts': 2.5}, 'robust_starts'),
                                          ({'design_search_s': -1.0}, 'design_search_s'),
                                          ({'force_margin': 'a'}, 'force_margin'),
                                          ({'force_margin': 1.0}, 'out of range'),
                                          ({'scenario_rounds': 0}, 'out of range')])
def test_bad_settings_are_refused(values, word):
    with pytest.raises(ValueError, match=word):
        load_planner_settings(values)
