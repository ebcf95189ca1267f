"""More test helpers (next to ``ros_helpers``): a small cached checkpoint, a fake arm publishing
the simulator's state topics, and reading recordings with ``rosbags``.

* :func:`small_checkpoint` trains (once per machine and training-code version; cached under the
  temporary directory, guarded by a file lock so parallel sessions share it) the tiny checkpoint
  ``origami-train --task one_obstacle --design S4 --timesteps 4096 --n-envs 8 --n-steps 256``:
  about 30-60 s on the shared 2-core machine the first time, free afterwards.
  ``ORIGAMI_TEST_CHECKPOINT=<dir>`` uses that checkpoint instead.
* :func:`shipped_checkpoint` is ``checkpoints/one_obstacle/coopt`` when it is complete, else None.
* :class:`FakeArm` publishes ``/joint_states``, ``/vsj_stiffness``, ``/tip_pose`` (and
  ``/collision``) of a straight arm from a timer on a :class:`ros_helpers.TestNode`, and
  acknowledges every ``/tendon_command`` in ``tendon_<k>_command`` like the simulator; it
  can be paused and reset: enough to drive ``policy_node`` without the simulator.
* :func:`read_bag` returns ``{topic: [(log_time_ns, msg), ...]}`` and the connections' types.
"""
from __future__ import annotations

import fcntl
import hashlib
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable

# The cache key: the training command and what decides whether a checkpoint still loads and fits
# the arm (format, tasks/observation). Not the trainer's code: a checkpoint trained by an older
# trainer is as good a test input, and others edit that code all the time.
_TRAIN_INPUTS = ['origami_ros/coopt/checkpoint.py', 'config/tasks.yaml']
TRAIN_ARGS = ['--task', 'one_obstacle', '--design', 'S4', '--timesteps', '4096', '--n-envs', '8',
              '--n-steps', '256', '--no-progress']


def _train_key() -> str:
    h = hashlib.sha1(' '.join(TRAIN_ARGS).encode())
    for rel in _TRAIN_INPUTS:
        p = REPO / rel
        files = sorted(p.rglob('*.py')) if p.is_dir() else [p]
        for f in files:
            if f.is_file():
                h.update(str(f.relative_to(REPO)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


def small_checkpoint() -> Path:
    """Path of the small test checkpoint (trained on first use, then cached)."""
    env = os.environ.get('ORIGAMI_TEST_CHECKPOINT')
    if env:
        return Path(env)
    from origami_ros.coopt.checkpoint import is_complete
    base = Path(tempfile.gettempdir()) / f'origami_ros_test_ckpt_{_train_key()}'
    out = base / 'one_obstacle_S4'
    if is_complete(out):
        return out
    base.mkdir(parents=True, exist_ok=True)
    with open(base.parent / (base.name + '.lock'), 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not is_complete(out):
            env = dict(os.environ, OMP_NUM_THREADS='1', PYTHONPATH=str(REPO))
            r = subprocess.run([PYTHON, '-m', 'origami_ros.cli.train', *TRAIN_ARGS, '--out',
                                str(out)], cwd=str(REPO), env=env, capture_output=True,
                               text=True, timeout=600)
            if r.returncode != 0 or not is_complete(out):
                raise RuntimeError(f'training the test checkpoint failed ({r.returncode}):\n'
                                   f'{r.stdout[-2000:]}\n{r.stderr[-4000:]}')
    return out


def shipped_checkpoint() -> Path | None:
    from origami_ros.coopt.checkpoint import is_complete
    p = REPO / 'checkpoints' / 'one_obstacle' / 'coopt'
    return p if is_complete(p) else None


class FakeArm:
    """Publishes a straight arm's state at ``rate_hz`` from a timer on ``tn`` (a TestNode)."""

    def __init__(self, tn, n_modules: int = 5, rate_hz: float = 50.0, stiffness: float = 1.0,
                 frame_id: str = 'base_link', ns: str = ''):
        from geometry_msgs.msg import PoseStamped
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Float64MultiArray
        self.tn, self.n = tn, n_modules
        self.running = True
        self.count = 0
        self._JointState, self._PoseStamped = JointState, PoseStamped
        self._Float, self._Bool = Float64MultiArray, Bool
        self.pub_js = tn.publisher(JointState, f'{ns}/joint_states')
        self.pub_s = tn.publisher(Float64MultiArray, f'{ns}/vsj_stiffness')
        self.pub_tip = tn.publisher(PoseStamped, f'{ns}/tip_pose')
        self.pub_coll = tn.publisher(Bool, f'{ns}/collision')
        self.applied = [0.0, 0.0, 0.0]
        self.sub_cmd = tn.node.create_subscription(Float64MultiArray, f'{ns}/tendon_command',
                                                   self._on_command, 10)
        self.stiffness = [float(stiffness)] * (3 * n_modules)
        self.tip_z = (37.5 * n_modules + 1.5) * 1e-3
        self.collision = False
        self.frame_id = frame_id
        self.timer = tn.node.create_timer(1.0 / rate_hz, self._tick)

    def _on_command(self, msg):
        if self.running:
            self.applied = [float(v) for v in msg.data]

    def reset(self):
        """Like sim_node's reset: the applied command jumps to 0."""
        self.applied = [0.0, 0.0, 0.0]

    def _tick(self):
        if not self.running:
            return
        now = self.tn.node.get_clock().now().to_msg()
        js = self._JointState()
        js.header.stamp, js.header.frame_id = now, self.frame_id
        js.name = [f'tendon_{k}' for k in (1, 2, 3)] + [
            f'vsj_{j}_{k}' for j in range(1, self.n + 1) for k in (1, 2, 3)] + [
            f'tendon_{k}_command' for k in (1, 2, 3)]
        js.position = [0.0] * (3 + 3 * self.n) + list(self.applied)
        js.effort = [0.0] * (6 + 3 * self.n)
        self.pub_js.publish(js)
        self.pub_s.publish(self._Float(data=self.stiffness))
        tip = self._PoseStamped()
        tip.header.stamp, tip.header.frame_id = now, self.frame_id
        tip.pose.position.z = self.tip_z
        tip.pose.orientation.w = 1.0
        self.pub_tip.publish(tip)
        self.pub_coll.publish(self._Bool(data=self.collision))
        self.count += 1

    def close(self):
        self.tn.node.destroy_timer(self.timer)
        self.tn.node.destroy_subscription(self.sub_cmd)


def read_bag(path) -> tuple[dict[str, list[tuple]], dict[str, str], dict[str, int]]:
    """``(messages {topic: [(log_ns, msg)]}, types {topic: type}, summary counts {topic: n})``
    of an MCAP file, read and deserialized with ``rosbags``.
    """
    from rosbags.highlevel import AnyReader
    msgs: dict[str, list[tuple]] = {}
    with AnyReader([Path(path)]) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        counts = {c.topic: int(c.msgcount) for c in r.connections}
        for c, t, raw in r.messages():
            msgs.setdefault(c.topic, []).append((t, r.deserialize(raw, c.msgtype)))
    return msgs, types, counts


def wait_for_file(pattern_dir: Path, glob: str, timeout: float = 10.0) -> list[Path]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = sorted(Path(pattern_dir).glob(glob))
        if found:
            return found
        time.sleep(0.05)
    return []


def scripted_checkpoint(src, dst, action) -> Path:
    """A copy of checkpoint ``src`` at ``dst`` whose deterministic policy always returns
    ``action`` (the action head's weights zeroed, its bias set): a real checkpoint directory,
    loaded by the real code, with a known command sequence ``D_k = clip(k * 5 mm * action)``.
    """
    import shutil

    import numpy as np
    import torch
    from stable_baselines3 import PPO
    src, dst = Path(src), Path(dst)
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns('tensorboard'))
    model = PPO.load(str(dst / 'policy.zip'), device='cpu')
    net = model.policy.action_net
    with torch.no_grad():
        net.weight.zero_()
        net.bias.copy_(torch.as_tensor(np.asarray(action, dtype=np.float32)))
    model.save(str(dst / 'policy.zip'))
    return dst


def applied_mm(js) -> list[float]:
    """``tendon_<k>_command`` (mm) of a JointState: the command the arm applies."""
    idx = {n: i for i, n in enumerate(js.name)}
    return [js.position[idx[f'tendon_{k}_command']] * 1e3 for k in (1, 2, 3)]


def check_commands_follow_applied(cmds, joints, t0: float, step_mm: float = 5.0,
                                  window_s: float = 0.6) -> int:
    """Assert that every ``/tendon_command`` received since ``t0`` is within ``step_mm`` (per
    tendon) of an applied command the arm had published shortly before it; returns how many were
    checked.

    Messages are ordered by when they were *published* (DDS source timestamps, one clock on one
    machine), not by when the test's one executor happened to deliver them, and both collectors
    must subscribe with :func:`ros_helpers.qos_history` so that none is lost. The reference of a
    command published at ``t`` is the applied command (``tendon_<k>_command``) of the latest
    ``/joint_states`` published before ``t``, or the different applied command before that one
    (a state still in flight to the policy when it sent the command, e.g. the arm's state before
    a ``/reset``), each only if published at most ``window_s`` before ``t``: the policy holds
    when its inputs are older than its ``input_timeout`` (0.5 s), so a command without a recent
    state (say, a held command sent to a restarted simulator before its first state) fails.

    Args:
        cmds: a ``Collector`` of ``/tendon_command`` (Float64MultiArray, m).
        joints: a ``Collector`` of ``/joint_states``, started no later than ``cmds``.
        t0: monotonic receive time; earlier commands are not checked.
        step_mm: the step limit, mm.
        window_s: how old (s) a reference state may be when the command is published.

    Returns:
        The number of commands checked.
    """
    import bisect

    import numpy as np
    states = sorted((ts, np.asarray(applied_mm(m))) for m, ts in zip(joints.msgs, joints.sources))
    assert all(ts for ts, _ in states), 'no DDS source timestamps on /joint_states'
    ts_js = [ts for ts, _ in states]
    prev = [-1] * len(states)        # index of the latest earlier state with another command
    for i in range(1, len(states)):
        differs = np.any(np.abs(states[i - 1][1] - states[i][1]) > 1e-9)
        prev[i] = i - 1 if differs else prev[i - 1]
    window = window_s * 1e9
    n = 0
    for m, t, tc in zip(cmds.msgs, cmds.times, cmds.sources):
        if t < t0:
            continue
        assert tc, 'no DDS source timestamp on /tendon_command'
        cmd = np.asarray(m.data) * 1e3
        i = bisect.bisect_left(ts_js, tc) - 1
        assert i >= 0 and tc - ts_js[i] <= window, \
            (f'command {np.round(cmd, 3).tolist()} mm published without a /joint_states in the '
             f'{window_s} s before it (latest: '
             f'{"none" if i < 0 else f"{(tc - ts_js[i]) * 1e-9:.3f} s earlier"})')
        refs = [states[i][1]]
        if prev[i] >= 0 and tc - ts_js[prev[i]] <= window:
            refs.append(states[prev[i]][1])
        assert any(np.all(np.abs(cmd - a) <= step_mm + 1e-6) for a in refs), \
            (f'command {np.round(cmd, 3).tolist()} mm is more than {step_mm} mm from the applied '
             f'command(s) {[np.round(a, 3).tolist() for a in refs]} mm published before it')
        n += 1
    return n


def check_arm_never_jumps(joints, t0: float, step_mm: float = 5.0) -> int:
    """Assert that the arm's applied command never changed by more than ``step_mm`` per tendon
    from one ``/joint_states`` to the next of the same publisher (one simulator process), except
    to 0 (its ``/reset``); returns how many changes were checked.

    What the arm did, as opposed to what was sent (:func:`check_commands_follow_applied`); with
    ``sim_node``'s ``max_command_step`` it is the arm's own guard that holds it.

    Args:
        joints: a ``Collector`` of ``/joint_states`` (with :func:`ros_helpers.qos_history`).
        t0: monotonic receive time; earlier states are not checked.
        step_mm: the step limit, mm.

    Returns:
        The number of changes of the applied command checked.
    """
    import numpy as np
    last: dict = {}
    n = 0
    by_source = sorted(zip(joints.sources, joints.msgs, joints.times, joints.gids),
                       key=lambda x: x[0])
    for _, m, t, gid in by_source:
        a = np.asarray(applied_mm(m))
        b = last.get(gid)
        last[gid] = a
        if b is None or t < t0 or np.all(np.abs(a - b) <= 1e-9):
            continue
        n += 1
        assert np.all(a == 0.0) or np.all(np.abs(a - b) <= step_mm + 1e-6), \
            (f'the arm jumped from {np.round(b, 3).tolist()} mm to {np.round(a, 3).tolist()} mm '
             f'from one /joint_states to the next')
    return n
