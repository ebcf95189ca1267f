"""First tries that work (issue 23): goals as people type them, one goal rule, fast --help.

No ROS graph here (the ROS items are in test_first_tries_ros.py and test_recorder_shutdown.py).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from doc_helpers import code_commands

from origami_ros.cli import bringup, reach
from origami_ros.cli.points import PointParser
from origami_ros.design.goal_rules import check_run_time_goal, workspace_radius_mm
from origami_ros.design.library import load_library
from origami_ros.envs.arrival import held_within
from origami_ros.envs.tasks import load_task

REPO = Path(__file__).resolve().parents[2]
G = [-45.0, 5.0, 55.0]


@pytest.mark.parametrize('argv', [['--goal', '-45,5,55'], ['--goal', '-45', '5', '55'],
                                  ['--goal=-45,5,55'], ['--goal', '-45, 5, 55'],
                                  ['--goal', '-4.5e1', '+5', '55.0']])
def test_reach_accepts_goals_as_typed(argv):
    args = reach.build_parser().parse_args(['--task', 'one_obstacle', *argv, '--json'])
    np.testing.assert_array_equal(args.goal, G)
    assert args.json and args.task == 'one_obstacle'


@pytest.mark.parametrize('argv', [['--goals', '-45,5,55;-50,0,50'],
                                  ['--goals=-45,5,55;-50,0,50'],
                                  ['--goals', '-45,5,55', '-50,0,50'],
                                  ['--goals', '-45 5 55; -50 0 50']])
def test_bringup_accepts_goal_lists_as_typed(argv):
    args = bringup.build_parser().parse_args([*argv, '--goal-timeout', '5'])
    np.testing.assert_array_equal(np.array(args.goals), [G, [-50.0, 0.0, 50.0]])
    assert args.goal_timeout == 5.0


@pytest.mark.parametrize('argv, words', [(['--goal', '1,2'], 'three numbers'),
                                         (['--goal', '-1', '2'], 'three numbers'),
                                         (['--goal', '1,nan,3'], 'finite'),
                                         (['--goal', 'a,b,c'], 'three numbers')])
def test_bad_points_are_usage_errors(argv, words, capsys):
    with pytest.raises(SystemExit) as e:
        reach.build_parser().parse_args(['--task', 'one_obstacle', *argv])
    assert e.value.code == 2 and words in capsys.readouterr().err


def test_one_helper_for_every_point_option():
    """Every CLI option that takes a point is a PointParser one (no copy of the parsing)."""
    for mod in (reach, bringup):
        ap = mod.build_parser()
        assert isinstance(ap, PointParser)
    assert set(reach.build_parser()._point_options) == {'--goal'}
    assert set(bringup.build_parser()._point_options) == {'--goals'}


def _imports(*args) -> set[str]:
    p = subprocess.run([sys.executable, '-X', 'importtime', '-m', *args], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    return {line.split('|')[-1].strip() for line in p.stderr.splitlines()
            if line.startswith('import time:')}, p


@pytest.mark.parametrize('args', [['origami_ros.cli.reach', '--help'],
                                  ['origami_ros.cli.reach', '--task', 'one_obstacle',
                                   '--goal', '1,2'],
                                  ['origami_ros.cli.bringup', '--help'],
                                  ['origami_ros.cli.bringup', '--goals', '-1,2']])
def test_help_and_argument_errors_load_nothing_heavy(args):
    """--help / a bad argument answer before torch, rclpy, numba or the planner are imported."""
    mods, p = _imports(*args)
    assert p.returncode in (0, 2), p.stderr[-2000:]
    heavy = {m for m in mods if m.split('.')[0] in ('torch', 'rclpy', 'numba', 'scipy',
                                                     'stable_baselines3', 'gymnasium')}
    heavy |= {m for m in mods if m.startswith(('origami_ros.design.planner',
                                                 'origami_ros.model.forward'))}
    assert not heavy, sorted(heavy)[:10]


def test_goal_rule_in_region_outside_region_and_unreachable():
    spec = load_task('one_obstacle')
    v = check_run_time_goal(G, spec)
    assert v.verdict == 'in_region' and v.in_goal_region and not v.refused and not v.message
    v = check_run_time_goal([100.0, 100.0, 50.0], spec)       # the goal
    assert v.verdict == 'outside_region' and not v.refused
    assert 'outside the goal region' in v.message and 'planned and driven' in v.message
    assert v.fields()['in_goal_region'] is False and v.fields()['warning'] == v.message
    lib = load_library('one_obstacle', spec.n_modules)
    for far in ([-300.0, 0.0, 50.0], [0.0, 0.0, 400.0], [-50.0, 0.0, -20.0]):
        v = check_run_time_goal(far, spec)
        assert v.refused and 'outside the workspace' in v.message
        # the closest reachable point known: the nearest library tip (brute force)
        d = np.linalg.norm(lib.tip - np.asarray(far), axis=1)
        np.testing.assert_allclose(v.closest_tip_mm, lib.tip[np.argmin(d)])
        assert np.linalg.norm(v.closest_tip_mm) <= workspace_radius_mm(spec.n_modules)
        f = v.fields()
        assert f['reason'] == 'outside_workspace' and f['closest_distance_mm'] == pytest.approx(
            float(np.min(d)), abs=1e-3)


def test_unreachable_goal_is_refused_at_once_by_reach_and_bringup():
    """The same goal, the same rule: exit 2 at once with the closest point, nothing planned."""
    far = '-300,0,50'
    for args in (['origami_ros.cli.reach', '--task', 'one_obstacle', '--goal', far],
                 ['origami_ros.cli.bringup', '--goals', f'{G[0]},{G[1]},{G[2]};{far}']):
        mods, p = _imports(*args)
        assert p.returncode == 2, p.stderr[-2000:]
        assert 'outside the workspace' in p.stderr and 'closest reachable point' in p.stderr
        assert not any(m.startswith(('rclpy', 'origami_ros.design.planner', 'torch'))
                       for m in mods)
    summary = json.loads(p.stdout.strip().splitlines()[-1])['summary']
    assert summary['exit_code'] == 2 and 'entry 2' in summary['error']


def test_arrival_count():
    held = 0
    for d, want in ((2.0, 1), (2.9, 2), (3.5, 0), (1.0, 1), (np.nan, 0)):
        held = held_within(held, d, 3.0)
        assert held == want
    np.testing.assert_array_equal(held_within(np.array([0, 2, 5]), [1.0, 4.0, 0.5], 3.0),
                                  [1, 0, 6])


def _documented_commands():
    """Every ``origami-reach`` / ``origami-bringup`` line of code in README and docs/."""
    out = []
    for md in [REPO / 'README.md', *sorted((REPO / 'docs').glob('*.md'))]:
        for words in code_commands(md.read_text(), ('origami-reach', 'origami-bringup')):
            if not any(w.startswith('[') or w in ('DIR', 'FILE') for w in words):
                out.append((md.name, words))
    return out


def test_documented_goal_commands_parse_as_typed():
    """The README's and docs' commands, typed as shown, are accepted (no argparse error)."""
    cmds = _documented_commands()
    assert any(w[0] == 'origami-reach' and '--goal' in w for _, w in cmds)
    assert any(w[0] == 'origami-bringup' and '--goals' in w for _, w in cmds)
    for where, words in cmds:
        mod = reach if words[0] == 'origami-reach' else bringup
        try:
            mod.build_parser().parse_args(words[1:])
        except SystemExit as e:
            raise AssertionError(f'{where}: {" ".join(words)} is refused') from e


def test_controller_ends_the_episode_on_arrival():
    """PolicyController (policy_node's logic): 3 steps with the tip within 3 mm end it."""
    from origami_ros.control.policy_controller import PolicyController  # noqa: PLC0415
    from origami_ros.envs.tasks import build_observation  # noqa: PLC0415
    goal = np.array([-50.0, 0.0, 50.0])
    tips = iter([goal + [10, 0, 0], goal + [2, 0, 0], goal + [4, 0, 0], goal + [1, 1, 0],
                 goal + [0, 2, 0], goal + [0, 0, 0.5], goal])

    def run(arrive_steps):
        c = PolicyController(act=lambda obs: np.array([0.2, 0.0, 0.0]),
                             build_obs=build_observation, n_modules=5, goal_mm=goal,
                             b_ini=20.0, wait_updates=1, max_steps=10,
                             arrive_steps=arrive_steps, arrive_mm=3.0)
        kinds, t = [], 0.0
        for tip in [goal + [10, 0, 0]] + list(tips_list):
            c.set_applied(c.d_cmd, t)
            c.set_joint_states(np.zeros((5, 3)), t)
            c.set_stiffness(np.full(15, 1.0), t)
            c.set_tip(tip, t)
            kinds.append(c.tick(t + 0.01, True).kind)
            t += 0.1
            if c.done:
                break
        return c, kinds

    tips_list = list(tips)
    c, kinds = run(3)
    # held count per tick: far, 10 mm (0), 2 (1), 4 (0), 1.4 (1), 2 (2), 0.5 mm (3): arrived
    assert c.done_reason == 'arrived' and kinds[-1] == 'done', kinds
    assert c.steps == 6 and kinds.count('command') == 6
    c, kinds = run(0)                       # off: the episode runs on
    assert not c.done and c.steps == len(kinds)
