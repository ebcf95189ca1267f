"""scene_eval's resumable runs: a cut run continues the items already in its --out.

It does so only after checking they were made with the same settings and are this run's first
items.

The planner is replaced by a stub that counts its calls (the resume logic is what is tested,
not the planner), so each run is a fraction of a second.
"""
from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from origami_ros.cli import evaluate
from origami_ros.coopt import checkpoint
from origami_ros.design import scene_eval
from origami_ros.envs.scene import generated_scenes


@pytest.fixture
def planned(monkeypatch):
    calls = []

    def fake_plan(goal, spec, seed=0, time_limit_s=10.0, model=None):
        calls.append(list(goal))
        return SimpleNamespace(feasible=False, solve_s=0.01, stats={'cpu_s': 0.01},
                               method='stub', final_distance_mm=9.0)
    monkeypatch.setattr(scene_eval, 'plan_in_scene', fake_plan)
    return calls


def _run(out, *extra):
    return scene_eval.main(['--scenes', *extra[:1], '--seed', '100', '--cem-time', '0',
                            '--controllers', 'model', '--out', str(out), *extra[1:]])


def test_a_cut_run_continues_where_it_stopped(tmp_path, planned):
    out = tmp_path / 'gen.json'
    assert _run(out, '2') == 0
    first = json.loads(out.read_text())
    assert len(planned) == 2 and first['complete'] and len(first['items']) == 2
    # mark the stored items: a resumed run must keep them as they are, not measure them again
    first['items'][0]['kept'] = True
    out.write_text(json.dumps(first))
    assert _run(out, '5') == 0
    res = json.loads(out.read_text())
    assert len(planned) == 2 + 3                          # only the 3 new items were planned
    assert [r['scene'] for r in res['items']] == [s.source for s, _ in
                                                  generated_scenes(5, 100)]
    assert res['items'][0].get('kept') is True
    assert res['summary']['n'] == 5 and [s['first_item'] for s in res['sessions']] == [0, 2]
    assert all('plan_wall_s' in r for r in res['items'])


@pytest.mark.parametrize('change, named', [
    (['--time-limit', '5'], 'time_limit_s differs'),
    (['--cpu-clock'], 'clock differs'),
    (['--controllers', 'model,open_loop'], 'controllers differs')])
def test_other_settings_are_refused_naming_the_setting(tmp_path, planned, capsys, change,
                                                       named, monkeypatch):
    monkeypatch.setattr(scene_eval, 'use_cpu_clock', lambda: None)    # keep the planner as is
    out = tmp_path / 'gen.json'
    assert _run(out, '1') == 0
    before = out.read_text()
    args = ['--scenes', '2', '--seed', '100', '--cem-time', '0', '--controllers', 'model',
            '--out', str(out)]
    i = args.index(change[0]) if change[0] in args else None
    if i is not None:
        args[i + 1] = change[1]
    else:
        args += change
    assert scene_eval.main(args) == 2
    assert named in capsys.readouterr().err
    assert out.read_text() == before                      # the file is left as it was
    assert len(planned) == 1


def test_other_items_or_fewer_are_refused(tmp_path, planned, capsys):
    out = tmp_path / 'gen.json'
    assert _run(out, '3') == 0
    assert scene_eval.main(['--scenes', '3', '--seed', '101', '--cem-time', '0',
                            '--controllers', 'model', '--out', str(out)]) == 2
    assert 'source_seed differs' in capsys.readouterr().err
    # same settings, but the file's second goal is not this run's second goal
    res = json.loads(out.read_text())
    res['items'][1]['goal_mm'][2] += 0.01
    out.write_text(json.dumps(res))
    assert _run(out, '3') == 2
    assert 'item 1 differs' in capsys.readouterr().err
    assert _run(out, '2') == 2
    assert 'only 2' in capsys.readouterr().err
    assert _run(out, '3', '--restart') == 0 and len(planned) == 6     # started over


def test_a_file_from_before_settings_were_saved_is_checked_on_what_it_has():
    items = generated_scenes(2, 100)
    legacy = {'task': 'reach', 'time_limit_s': 10.0, 'cem_cpu_s': 4.0, 'seed': 0,
              'clock': 'cpu', 'numba_threads': '1',
              'items': [{'scene': items[0][0].source, 'n_boxes': len(items[0][0]),
                         'goal_mm': items[0][1].round(4).tolist(), 'feasible': False}]}
    now = {'task': 'reach', 'time_limit_s': 10.0, 'cem_cpu_s': 4.0, 'seed': 0, 'clock': 'cpu',
           'numba_threads': '1', 'controllers': ['model', 'policy', 'open_loop']}
    assert len(scene_eval.resume_rows(legacy, now, items)) == 1
    with pytest.raises(scene_eval.ResumeError, match='numba_threads differs'):
        scene_eval.resume_rows(legacy, dict(now, numba_threads=None), items)


def test_origami_eval_continues_and_restarts(tmp_path, planned, monkeypatch):
    # the search, the policy and its digest stubbed too: no goal is feasible, none is driven
    monkeypatch.setattr(scene_eval, 'cem_plan', lambda *a, **k: {
        'feasible': False, 'solve_s': 0.01, 'cpu_s': 0.01, 'final_distance_mm': 9.0})
    monkeypatch.setattr(checkpoint, 'load_policy', lambda *a, **k: None)
    monkeypatch.setattr(scene_eval, 'checkpoint_id', lambda ck: 'stub')
    out = tmp_path / 'scenes.json'
    args = ['--scenes', '2', '--seed', '100', '--out', str(out)]
    assert evaluate.main(args) == 0 and len(planned) == 2
    assert evaluate.main(args) == 0 and len(planned) == 2        # all done: nothing re-planned
    assert evaluate.main([*args, '--restart']) == 0 and len(planned) == 4


def test_planner_seeds_per_goal_or_zero_and_a_mixed_resume_is_refused(tmp_path, monkeypatch,
                                                                     capsys):
    seeds = []

    def fake_plan(goal, spec, seed=0, time_limit_s=10.0, model=None):
        seeds.append(seed)
        return SimpleNamespace(feasible=False, solve_s=0.01, stats={'cpu_s': 0.01},
                               method='stub', final_distance_mm=9.0)
    monkeypatch.setattr(scene_eval, 'plan_in_scene', fake_plan)
    out = tmp_path / 'gen.json'
    assert _run(out, '3') == 0                           # generated scenes: seed 0 for all
    assert seeds == [0, 0, 0]
    assert [r['planner_seed'] for r in json.loads(out.read_text())['items']] == [0, 0, 0]
    assert _run(out, '4', '--planner-seeds', 'goal') == 2    # 'seed + item' is another run
    assert 'seed differs' in capsys.readouterr().err and seeds == [0, 0, 0]
    assert _run(out, '3', '--planner-seeds', 'goal', '--restart') == 0
    assert seeds[3:] == [100, 101, 102]                  # --seed 100 + the item's index
