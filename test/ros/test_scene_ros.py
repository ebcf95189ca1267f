"""A scene change mid-episode through real processes (issue 24): sim_node, scheduler, policy_node.

The sim node publishes its obstacles on /scene (transient-local). While the any-goal policy
drives to a goal, the test publishes a new scene: the episode ends, the goal is planned again
in the new scene and served in the reconfiguration order (plan, tendons seen released, heat,
drive), the sim node takes the new boxes (its /scene and /collision follow them). A scene in
which the arm already collides is refused by both nodes with the reason, and the obstacles stay.
"""
from __future__ import annotations

import json
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from std_msgs.msg import Bool, String
from visualization_msgs.msg import MarkerArray

from origami_ros.envs.collision import Box, box_arrays
from origami_ros.envs.scene import Scene, task_scene
from origami_ros.locate import default_checkpoint
from origami_ros.nodes.policy_node import QOS_STATUS
from origami_ros.nodes.scene_topic import QOS_SCENE, scene_from_marker_array, scene_to_marker_array

GOAL_MM = [-55.0, 5.0, 45.0]
# the task's wall and a new box beside the goal region, clear of the arm wherever it is now
NEW = Scene(task_scene('one_obstacle').boxes + (Box((-45.0, 62.0, 30.0), (16.0, 20.0, 60.0),
                                                    yaw_deg=25.0),))
# a slab through the first module, wherever the rest of the arm is
ON_ARM = Scene((Box((0.0, 0.0, 15.0), (90.0, 90.0, 4.0), yaw_deg=10.0),))


@pytest.fixture(scope='module')
def rig(module_process, test_node):
    ck = default_checkpoint('one_obstacle', 'any_goal')
    assert ck is not None
    tn = test_node
    status = tn.collect(String, '/goal_status', qos=QOS_STATUS, maxlen=1000)
    scenes = tn.collect(MarkerArray, '/scene', qos=QOS_SCENE, maxlen=100)
    collision = tn.collect(Bool, '/collision')       # the sim's check, every tick
    goal_pub = tn.publisher(PoseStamped, '/goal_pose')
    scene_pub = tn.publisher(MarkerArray, '/scene', qos=QOS_SCENE)
    sim = module_process('origami_ros.nodes.sim_node', params={'task': 'one_obstacle',
                                                               'tau': 0.1})
    sched = module_process('origami_ros.nodes.stiffness_scheduler',
                           params={'settle_time': 0.5, 'design_file': str(ck)})
    pol = module_process('origami_ros.nodes.policy_node',
                         params={'checkpoint': str(ck), 'rate_hz': 20.0,
                                 'planner_time_limit': 60.0,
                                 # every episode runs its 100 steps (no end on arrival), so
                                 # that the new scene comes mid-episode
                                 'arrival_hold_steps': 0})
    assert pol.wait_for_output('any goal: waiting for /goal_pose', 90, tn.executor), pol.output()
    assert tn.wait_for_subscriber('/goal_pose', 30)
    yield dict(tn=tn, status=status, scenes=scenes, goal_pub=goal_pub, scene_pub=scene_pub,
               collision=collision, procs=(sim, sched, pol))


def _statuses(rig, since=0.0):
    return [json.loads(m.data) for m in rig['status'].since(since)]


def _wait(rig, pred, timeout, what):
    ok = rig['tn'].spin_until(pred, timeout)
    assert ok, (what, _statuses(rig)[-10:], rig['procs'][2].output()[-3000:],
                rig['procs'][0].output()[-1500:])


def _sim_scene(rig):
    """The last scene the sim node published.

    Its publisher is that of the first /scene message (the sim node's latched one, received
    before the test publishes any).
    """
    c = rig['scenes']
    if not len(c):
        return None
    sim = c.gids[0]
    mine = [m for m, g in zip(list(c.msgs), list(c.gids)) if g == sim]
    return scene_from_marker_array(mine[-1])


def test_scene_change_mid_episode_replans_in_order(rig):
    tn = rig['tn']
    # the sim node's latched /scene: the task's wall
    _wait(rig, lambda: _sim_scene(rig) is not None, 30, 'no /scene from sim_node')
    np.testing.assert_allclose(box_arrays(_sim_scene(rig)), box_arrays(task_scene('one_obstacle')),
                               atol=1e-9)
    t0 = time.monotonic()
    m = PoseStamped()
    m.header.frame_id = 'base_link'
    m.pose.position.x, m.pose.position.y, m.pose.position.z = (v * 1e-3 for v in GOAL_MM)
    m.pose.orientation.w = 1.0
    rig['goal_pub'].publish(m)
    _wait(rig, lambda: any(s['status'] == 'driving' for s in _statuses(rig, t0)), 240,
          'the goal was not driven')
    first = [s for s in _statuses(rig, t0) if s['status'] == 'driving'][0]['goal_id']
    tn.spin_for(0.5)                                      # mid-episode
    t1 = time.monotonic()
    rig['scene_pub'].publish(scene_to_marker_array(NEW))
    # the goal is planned again in the new scene and served in the reconfiguration order
    _wait(rig, lambda: any(s['status'] == 'driving' and s['goal_id'] != first
                           for s in _statuses(rig, t1)), 240, 'not re-planned and driven')
    after = _statuses(rig, t1)
    assert after[0]['status'] == 'scene' and after[0]['n_boxes'] == 2, after
    new_id = [s for s in after if s['status'] == 'planning'][0]['goal_id']
    order = [s['status'] for s in after if s['goal_id'] == new_id]
    assert order[:4] == ['planning', 'releasing', 'heating', 'driving'], order
    assert np.allclose(after[1]['goal_mm'], GOAL_MM, atol=1e-3)
    assert not any(s['status'] == 'done' and s['goal_id'] == first for s in after)
    # the sim node took the new boxes and says so on /scene
    _wait(rig, lambda: len(_sim_scene(rig)) == 2, 10, 'sim_node did not take the new scene')
    np.testing.assert_allclose(box_arrays(_sim_scene(rig)), box_arrays(NEW), atol=1e-9)
    _wait(rig, lambda: any(s['status'] == 'done' and s['goal_id'] == new_id
                           for s in _statuses(rig, t1)), 240, 'the re-planned goal never ended')
    done = [s for s in _statuses(rig, t1) if s['status'] == 'done'][-1]
    assert done['success'] and not done['collided'], done
    # safely: the sim's own collision check (old boxes, then new) never fired meanwhile
    ticks = [m.data for m in rig['collision'].since(t0)]
    assert len(ticks) > 100 and not any(ticks), f'{sum(ticks)} of {len(ticks)} ticks collided'


def test_scene_the_arm_collides_in_is_refused(rig):
    t0 = time.monotonic()
    before = box_arrays(_sim_scene(rig))
    rig['scene_pub'].publish(scene_to_marker_array(ON_ARM))
    _wait(rig, lambda: any(s['status'] == 'scene_refused' for s in _statuses(rig, t0)), 30,
          'policy_node did not refuse the scene')
    refused = [s for s in _statuses(rig, t0) if s['status'] == 'scene_refused'][0]
    assert 'already collides with box 0' in refused['reason'], refused
    sim = rig['procs'][0]
    assert sim.wait_for_output('refused: the arm already collides', 15, rig['tn'].executor), \
        sim.output()[-2000:]
    rig['tn'].spin_for(0.5)
    np.testing.assert_allclose(box_arrays(_sim_scene(rig)), before, atol=1e-9)
    assert all(p.alive() for p in rig['procs'])
