"""A goal behind a new box, end to end: ``origami-reach --scene`` (planner, policy + guard).

The box is one the obstacle-free plan for the goal runs into; with the scene the planner goes
round it, and every command the CLI reports, re-simulated here step by step on the model, keeps
the arm clear of the box (points sampled densely on every link and plate edge, a distance of the
test's own). Bad scenes are refused before anything moves.
"""
import json

import numpy as np
from scipy.spatial.transform import Rotation

from origami_ros.cli.reach import main as reach_main
from origami_ros.design import plan_reach
from origami_ros.design.tendon_paths import simulate_paths
from origami_ros.envs.collision import Box, arm_segments
from origami_ros.envs.scene import Scene, save_scene
from origami_ros.model import ForwardModel

GOAL = [-52.0, 0.0, 48.0]
# a thick wall turned by -20 degrees between the base and the goal
WALL = Box(center=(-30.0, 0.0, 25.0), size=(8.0, 60.0, 50.0), yaw_deg=-20.0)


def sampled_clearance(plate_poses, box, n=120):
    """Smallest distance of points sampled on every segment to the box (own method)."""
    p0, p1 = arm_segments(plate_poses)
    s = np.linspace(0.0, 1.0, n)[:, None]
    pts = (p0[..., None, :] + s * (p1 - p0)[..., None, :]).reshape(-1, 3)
    R = Rotation.from_euler('z', box.yaw_deg, degrees=True)
    q = R.inv().apply(pts - box.center)
    h = 0.5 * np.asarray(box.size)
    return float(np.linalg.norm(q - np.clip(q, -h, h), axis=1).min())


def test_goal_behind_a_new_box(tmp_path, capsys):
    model = ForwardModel(n_modules=5)
    free = plan_reach(GOAL, 'reach', time_limit_s=5.0)
    _, mc, _ = simulate_paths(model, free.stiffness[None], free.tendon_path[None], [WALL])
    assert mc[0] < 0.0                     # the box is in the way of the obstacle-free plan
    f = save_scene(Scene((WALL,)), tmp_path / 'wall.yaml')
    # a generous time limit: the planner needs ~3.5 s of CPU here, more on a loaded machine
    rc = reach_main(['--task', 'reach', '--scene', str(f), f'--goal={GOAL[0]},0,{GOAL[2]}',
                     '--json', '--time-limit', '60'])
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and out['success'] and not out['collided'], out
    assert out['scene'] == str(f) and out['n_boxes'] == 1
    cmds = np.array([[0.0, 0.0, 0.0]] + out['tendon_commands_mm'])
    eq = None
    worst = np.inf
    for d in cmds:                          # the episode's quasi-static steps, warm-started
        eq = model.solve(d, np.array(out['stiffness']), start=eq)
        worst = min(worst, sampled_clearance(eq.plate_poses, WALL))
    assert worst >= 1.0                     # never within the 1 mm clearance
    assert np.linalg.norm(eq.tip_position - GOAL) < 3.0


def test_bad_scenes_are_refused(tmp_path, capsys):
    on_arm = save_scene(Scene((Box((0.0, 0.0, 100.0), (60.0, 60.0, 4.0)),)), tmp_path / 'a.yaml')
    assert reach_main(['--task', 'reach', '--scene', str(on_arm), '--goal=-50,0,50']) == 2
    err = capsys.readouterr().err
    assert 'refused' in err and 'already collides with box 0' in err
    bad = tmp_path / 'b.yaml'
    bad.write_text('obstacles:\n  - {center: [1, 2, 3], size: [1, 1]}\n')
    assert reach_main(['--task', 'reach', '--scene', str(bad), '--goal=-50,0,50']) == 2
    assert 'obstacles[0].size' in capsys.readouterr().err
