"""Closed loop of four node processes against an offline evaluation of the same checkpoint.

sim_node, stiffness_scheduler, policy_node and episode_recorder as four separate
processes drive the arm for one episode; the recording matches an offline ``origami-eval --mcap``
run of the same checkpoint within 1 mm at the end (both files read with rosbags), and step by
step the commands are the same.

Checkpoint: the shipped ``checkpoints/one_obstacle/coopt`` when it is there (then the episode
must also succeed: within 3 mm of the goal, no collision); otherwise the small test checkpoint
(ros_helpers.small_checkpoint), which does not reach the goal but must still match offline.
The heaters use a 0.1 s lag (as the bringup does) so the joints sit on the design stiffness.
"""
import json
import subprocess
import sys

import numpy as np
from std_msgs.msg import Bool, String

from origami_ros.envs.tasks import load_task
from origami_ros.nodes.common import QOS_LATCHED

from ros_helpers import REPO, read_bag, ros_env, shipped_checkpoint, small_checkpoint

POLICY_RATE = 20.0


def _bag_arrays(path):
    msgs, types, counts = read_bag(path)
    cmds = np.array([list(m.data) for _, m in msgs['/tendon_command']]) * 1e3          # mm
    tips = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                     for _, m in msgs['/tip_pose']]) * 1e3
    coll = any(m.data for _, m in msgs['/collision'])
    return cmds, tips, coll, types


def test_closed_loop_matches_offline_evaluation(node_process, test_node, tmp_path):
    shipped = shipped_checkpoint()
    ckpt = shipped or small_checkpoint()
    design = json.loads((ckpt / 'design.json').read_text())
    tn = test_node
    done = tn.collect(Bool, '/episode_done', qos=QOS_LATCHED)
    last = tn.collect(String, '/episode_recorder/last_episode', qos=QOS_LATCHED)
    procs = [
        node_process('origami_ros.nodes.sim_node',
                     params={'task': design['task'], 'tau': 0.1, 'marker_rate_hz': 0.0}),
        node_process('origami_ros.nodes.stiffness_scheduler',
                     params={'design_file': str(ckpt), 'settle_time': 1.0}),
        node_process('origami_ros.nodes.episode_recorder',
                     params={'output_dir': str(tmp_path), 'stop_delay': 0.5}),
        node_process('origami_ros.nodes.policy_node',
                     # the offline evaluation's fixed-length episode (no end on arrival)
                     params={'checkpoint': str(ckpt), 'rate_hz': POLICY_RATE,
                             'arrival_hold_steps': 0}),
    ]
    # meanwhile: the offline evaluation
    offline = tmp_path / 'offline' / 'eval.mcap'
    offline.parent.mkdir()
    ev = subprocess.run([sys.executable, '-m', 'origami_ros.cli.evaluate', str(ckpt), '--mcap',
                         str(offline)], env=ros_env(), cwd=str(REPO), capture_output=True,
                        text=True, timeout=120)
    assert ev.returncode == 0, ev.stderr[-3000:]
    summary = json.loads(ev.stdout)
    d_off, tips_off, coll_off, _ = _bag_arrays(offline)
    assert np.allclose(tips_off[-1], summary['final_tip_mm'])
    task = load_task(design['task'], int(design['n_modules']))

    def logs():
        return '\n\n'.join(f'--- {p.name}\n{p.output()[-3000:]}' for p in procs)

    ok = tn.spin_until(lambda: last.last is not None, 150)
    assert ok, f'no finished episode; /episode_done = {done.last}\n{logs()}'
    assert all(p.alive() for p in procs), logs()
    cmds, tips, collided, types = _bag_arrays(last.last.data)
    assert types['/tip_pose'] == 'geometry_msgs/msg/PoseStamped'
    assert cmds.shape == d_off.shape, (cmds.shape, d_off.shape, logs())
    cmd_err = np.abs(cmds - d_off).max()
    # the final recorded state is the arm's equilibrium for the last command
    tip_mm = tips[-1]
    final_err = float(np.linalg.norm(tip_mm - tips_off[-1]))
    dist = float(np.linalg.norm(tip_mm - task.goal))
    print(f'\nclosed loop vs offline ({ckpt}): {len(cmds)} steps, command error max '
          f'{cmd_err:.2e} mm, final tip error {final_err:.2e} mm, distance to goal {dist:.2f} mm '
          f'(offline {np.linalg.norm(tips_off[-1] - task.goal):.2f} mm), collided {collided}')
    assert final_err < 1.0
    assert cmd_err < 0.1          # step by step the same commands (in practice ~1e-15 mm)
    assert collided == coll_off
    if shipped is not None:
        assert dist < task.success_mm and not collided
