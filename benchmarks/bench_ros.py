#!/usr/bin/env python3
"""ROS-side speed benchmark: simulator tick, command-to-pose latency, policy inference.

    python benchmarks/bench_ros.py [--out out/bench_ros.json] [--checkpoint DIR] [--samples 150]

Measures, on 5 modules:

* **sim tick** (in this process): ``SimNode._tick`` -- heater lag, stiffness, warm-started
  forward solve, publishing every topic -- with the command changing every tick like a policy
  (5 mm steps) and like a 100 Hz stream (0.5 mm steps); also the bare ``ForwardModel.solve``.
* **latency** (sim_node in its own process, at ``rate_hz`` 50 and 100): the bench publishes a
  ``/tendon_command`` and times the arrival of the first ``/tip_pose`` that shows the arm at the
  equilibrium of that command (commands alternate between two displacements whose tips differ by
  centimetres; a pose matches when it is within 1e-3 mm of the ``ForwardModel`` tip for the
  command). Commands are sent at random phases of the tick, 0.5-1.5 periods apart. The
  simulator solves a changed command on arrival (``immediate_command``), at most once per
  ``immediate_min_interval`` periods; both the shipped cap (0.5) and the older one (1.0, where
  about half of the commands wait for the timer) are measured, interleaved in the same run.
* **sustained rate**: the ``/tip_pose`` rate received while a new command arrives every 10 ms
  (sim at 100 Hz), and the fraction of ticks whose pose reflects a new command.
* **policy inference**: ``LoadedPolicy.act`` on observations of an offline episode, and one full
  ``PolicyController`` step (observation + inference + clamping), for ``--checkpoint`` (default:
  the shipped checkpoints/one_obstacle/coopt, else the cached test checkpoint; skipped if none).

Prints a table and writes JSON; the machine (cores, CPU model, load average) is recorded. Targets:
100 Hz sustained, median command-to-pose latency < 10 ms.
"""
from __future__ import annotations

import argparse
import functools
import glob
import json
import math
import os
import platform
import random
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import rclpy
import torch
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from std_msgs.msg import Float64MultiArray

from origami_ros.control.policy_controller import PolicyController
from origami_ros.coopt.checkpoint import load_policy
from origami_ros.envs.core import ReachCore
from origami_ros.envs.tasks import build_observation, load_task
from origami_ros.locate import default_checkpoint
from origami_ros.model import ForwardModel
from origami_ros.model.params import ModelParams
from origami_ros.nodes.common import QOS_DEFAULT
from origami_ros.nodes.sim_node import SimNode

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from numpy.typing import ArrayLike

sys.path.insert(0, str(Path(__file__).resolve().parent))   # _report, also when loaded by path
from _report import cpu_model, write_report

ROOT = Path(__file__).resolve().parents[1]

STIFFNESS = 1.0   # every VSJ (the sim starts its joints there: initial_stiffness)




def stats(x: ArrayLike) -> dict:
    """Summary of samples ``x``: n, median, mean, p95, max, min (``{'n': 0}`` when empty)."""
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return {'n': 0}
    return {'n': int(a.size), 'median': float(np.median(a)), 'mean': float(a.mean()),
            'p95': float(np.percentile(a, 95)), 'max': float(a.max()), 'min': float(a.min())}


# ------------------------------------------------------------------------------------------
# sim tick, in process
# ------------------------------------------------------------------------------------------

def bench_sim_tick(n_ticks: int) -> dict:
    """In-process ``sim_node`` tick, its CPU and solve times (ms) for ``n_ticks`` commands.

    Two command streams (5 mm and 0.5 mm random steps), then the bare forward solve of 5 mm
    steps for comparison.
    """
    rclpy.init(args=['bench'])
    try:
        # joints at stiffness 1.0 (heated): at ambient (2.5) the force limit keeps the arm straight
        sim = SimNode(parameter_overrides=[Parameter('initial_stiffness', value=[STIFFNESS]),
                                           Parameter('marker_rate_hz', value=0.0)])
        sim._timer.cancel()
        rng = np.random.default_rng(0)
        out = {}
        for label, step in (('policy_5mm', 5.0), ('stream_0p5mm', 0.5)):
            d = np.array([20.0, 5.0, 0.0])
            sim.sim.command(d)
            sim._tick()
            t_tick, t_cpu, t_solve = [], [], []
            for _ in range(n_ticks):
                d = np.clip(d + rng.uniform(-step, step, 3), 0.0, 80.0)
                assert sim.sim.command(d), 'the command did not change'
                t0, c0 = time.perf_counter(), time.process_time()
                sim._tick()
                t_tick.append(time.perf_counter() - t0)
                t_cpu.append(time.process_time() - c0)
                t_solve.append(sim.solve_time)
            out[label] = {'tick_ms': stats(np.array(t_tick) * 1e3),
                          'tick_cpu_ms': stats(np.array(t_cpu) * 1e3),
                          'solve_ms': stats(np.array(t_solve) * 1e3)}
        sim.destroy_node()
    finally:
        rclpy.try_shutdown()
    fm = ForwardModel(5)
    S = np.full(15, STIFFNESS)
    eq = fm.solve(np.array([20.0, 5.0, 0.0]), S)
    d, ts = np.array([20.0, 5.0, 0.0]), []
    for _ in range(n_ticks):
        d = np.clip(d + rng.uniform(-5, 5, 3), 0.0, 80.0)
        t0 = time.perf_counter()
        eq = fm.solve(d, S, start=eq)
        ts.append(time.perf_counter() - t0)
    out['forward_solve_5mm_ms'] = stats(np.array(ts) * 1e3)
    return out


def bench_callback_ab(blocks: int, per_block: int = 50) -> dict:
    """CPU time of ``sim_node``'s command callback (solved and published on arrival), A/B.

    ``now``: the node as it is; ``former``: its hot path before issue 25's ROS row (scipy's
    ``Rotation`` for the seven quaternions of a tick, the ``/diagnostics`` statuses built every
    tick), patched in. Blocks of ``per_block`` commands (5 mm steps) alternate, in this process,
    so both see the same load; CPU time (``time.process_time``) is what the load changes least.
    """
    from scipy.spatial.transform import Rotation  # noqa: PLC0415

    import origami_ros.nodes.arm_common as arm_common  # noqa: PLC0415

    def scipy_quaternion(R: ArrayLike):
        return Rotation.from_matrix(np.asarray(R, float)).as_quat(canonical=True)

    rclpy.init(args=['bench'])
    fast = arm_common.quaternion_xyzw
    try:
        sim = SimNode(parameter_overrides=[Parameter('initial_stiffness', value=[STIFFNESS]),
                                           Parameter('marker_rate_hz', value=0.0),
                                           Parameter('immediate_min_interval', value=0.0)])
        sim._timer.cancel()
        due = sim.extras.due
        rng, d = np.random.default_rng(2), np.array([20.0, 5.0, 0.0])
        cpu: dict = {'now': [], 'former': []}
        to_tip, tip_at = [], []                # callback entry to /tip_pose's publish (now)
        publish_tip = sim.pub_tip.publish

        def timed_publish(m: PoseStamped) -> None:
            tip_at.append(time.perf_counter())
            publish_tip(m)

        sim.pub_tip.publish = timed_publish
        for blk in range(blocks):
            for v in (('former', 'now') if blk % 2 == 0 else ('now', 'former')):
                arm_common.quaternion_xyzw = scipy_quaternion if v == 'former' else fast
                sim.extras.due = (lambda now: True) if v == 'former' else due
                for k in range(per_block):
                    d = np.clip(d + rng.uniform(-5.0, 5.0, 3), 0.0, 80.0)
                    m = Float64MultiArray(data=[float(x) * 1e-3 for x in d])
                    n0, c0, t0 = sim.tick_count, time.process_time(), time.perf_counter()
                    sim._on_command(m)
                    c = time.process_time() - c0
                    assert sim.tick_count == n0 + 1, 'the command was not solved on arrival'
                    if k >= 5:                         # past the switch
                        cpu[v].append(c * 1e3)
                        if v == 'now':
                            to_tip.append((tip_at[-1] - t0) * 1e3)
        sim.destroy_node()
    finally:
        arm_common.quaternion_xyzw = fast
        rclpy.try_shutdown()
    out = {k: stats(v) for k, v in cpu.items()}
    out['ratio_mean'] = out['now']['mean'] / out['former']['mean']
    out['now_to_tip_publish_ms'] = stats(to_tip)     # wall time, the solve included
    out['loadavg'] = os.getloadavg()
    return out


def _publish_tip_last(self: SimNode, now: Any) -> None:
    """``SimNode._publish`` as it was before ``/tip_pose`` went first (main at 4bd1ef0).

    Every sensor read, the collision check and the arguments of ``publish_arm_state`` before
    the first message is published; the markers are off in the A/B.
    """
    from origami_ros.node_support.validation import finite_or  # noqa: PLC0415
    from origami_ros.nodes.arm_common import model_statuses  # noqa: PLC0415
    from origami_ros.nodes.arm_markers import publish_arm_state  # noqa: PLC0415

    eq, sim, p = self.sim.eq, self.sim, self.params
    stamp = now.to_msg()
    sensed = sim.sense()
    T_tip = np.eye(4)
    T_tip[:3, :3] = eq.tip_rotation
    T_tip[:3, 3] = sensed['tip_mm']
    publish_arm_state(
        self, stamp, p.frame_id, tip_T=T_tip, plate_poses=eq.plate_poses,
        displacement_mm=sensed['displacement_mm'], fold_angles=eq.vsj_angles,
        joint_stiffness=eq.stiffness, tension=sensed['tension'],
        command_mm=sim.applied_command_mm,
        stiffness=finite_or(sim.stiffness, sim.model.params.s_max),
        temperature_c=finite_or(sensed['temperature_c'], p.ambient),
        collided=self._collides())
    self.extras.source('model')
    if self.extras.due(now):
        self.extras.diagnostics(model_statuses(self.n, 'simulated', np.asarray(
            eq.tendon_displacement), sim.applied_command_mm, sensed['tension'],
            sim.thermal.temperature, sim.thermal.setpoint, 'model'), now)


def bench_tip_first_ab(blocks: int, per_block: int = 50, task: str = 'one_obstacle') -> dict:
    """``/tip_pose`` first in a tick, A/B in process: command callback to the tip's publication.

    The wall time from the command callback's entry to ``/tip_pose``'s ``publish``, and the
    callback's CPU time.
    ``now``: ``SimNode._publish``; ``tip_last``: :func:`_publish_tip_last` patched in. Blocks of
    ``per_block`` commands (5 mm steps) alternate; ``task`` gives the collision check obstacles
    (it ran before the tip's publication).
    """
    rclpy.init(args=['bench'])
    try:
        sim = SimNode(parameter_overrides=[Parameter('initial_stiffness', value=[STIFFNESS]),
                                           Parameter('marker_rate_hz', value=0.0),
                                           Parameter('immediate_min_interval', value=0.0),
                                           Parameter('task', value=task)])
        sim._timer.cancel()
        tip_at: list = []
        publish_tip = sim.pub_tip.publish

        def timed_publish(m: PoseStamped) -> None:
            tip_at.append(time.perf_counter())
            publish_tip(m)

        sim.pub_tip.publish = timed_publish
        rng, d = np.random.default_rng(3), np.array([20.0, 5.0, 0.0])
        out: dict = {v: {'to_tip': [], 'cpu': []} for v in ('now', 'tip_last')}
        for blk in range(blocks):
            for v in (('tip_last', 'now') if blk % 2 == 0 else ('now', 'tip_last')):
                if v == 'tip_last':
                    sim._publish = _publish_tip_last.__get__(sim)
                else:
                    sim.__dict__.pop('_publish', None)
                for k in range(per_block):
                    d = np.clip(d + rng.uniform(-5.0, 5.0, 3), 0.0, 40.0)
                    m = Float64MultiArray(data=[float(x) * 1e-3 for x in d])
                    n0, c0, t0 = sim.tick_count, time.process_time(), time.perf_counter()
                    sim._on_command(m)
                    c = time.process_time() - c0
                    assert sim.tick_count == n0 + 1, 'the command was not solved on arrival'
                    if k >= 5:
                        out[v]['to_tip'].append((tip_at[-1] - t0) * 1e3)
                        out[v]['cpu'].append(c * 1e3)
        sim.destroy_node()
    finally:
        rclpy.try_shutdown()
    res = {v: {'to_tip_publish_ms': stats(x['to_tip']), 'callback_cpu_ms': stats(x['cpu'])}
           for v, x in out.items()}
    res['task'] = task
    res['to_tip_median_ratio'] = (res['now']['to_tip_publish_ms']['median']
                                  / res['tip_last']['to_tip_publish_ms']['median'])
    res['loadavg'] = os.getloadavg()
    return res


# ------------------------------------------------------------------------------------------
# latency and sustained rate against a sim_node process
# ------------------------------------------------------------------------------------------

def pose_from_cdr(buf: bytes) -> tuple[float, np.ndarray]:
    """The stamp (s) and position (m) of a serialized ``PoseStamped`` (plain little-endian CDR).

    What the bench's raw subscription reads instead of deserializing the whole message: the
    header's ``sec``, ``nanosec`` and ``frame_id`` length, then the position's three doubles
    (8-aligned from the payload's start, after the 4-byte encapsulation header).

    Raises:
        ValueError: not plain little-endian CDR (e.g. XCDR2), or too short.
    """
    if len(buf) < 16 or buf[0] != 0 or buf[1] != 1:
        raise ValueError(f'not plain little-endian CDR (header {bytes(buf[:4])!r})')
    sec, nsec, n = struct.unpack_from('<iII', buf, 4)
    off = 16 + n
    off += -(off - 4) % 8
    if len(buf) < off + 24:
        raise ValueError(f'PoseStamped of {len(buf)} bytes too short')
    return sec + 1e-9 * nsec, np.array(struct.unpack_from('<3d', buf, off))


#: the bench's receiver (``Bench``): its executor, and whether it decodes /tip_pose raw
BENCH_EXECUTORS = ('events', 'single')


class Bench:
    """The benchmark's own ROS node: publishes ``/tendon_command``, records ``/tip_pose``.

    The receiver is an instrument, so it should add as little as it can of the latency it
    measures: by default it runs on rclpy's C++ ``EventsExecutor`` (no Python wait set rebuilt
    per spin) and subscribes raw, reading only the stamp and the position from the serialized
    message (:func:`pose_from_cdr`, checked against the full deserialization on the first
    poses). On the single-threaded executor the callback also gets the message info, i.e.
    Fast DDS's own publication and reception times, which split the latency into the sim's
    work before publishing, the transport, and this process's executor (the events executor
    does not pass the message info).

    Args:
        domain: the ROS domain id to join.
        executor: ``events`` or ``single`` (:data:`BENCH_EXECUTORS`).
        raw: subscribe raw (stamp and position only) rather than deserializing every pose.
    """

    def __init__(self, domain: int, executor: str = 'events', raw: bool = True) -> None:
        from origami_ros.nodes.runner import make_executor  # noqa: PLC0415

        self.rclpy = rclpy
        rclpy.init(args=['bench'], domain_id=domain)
        self.node = rclpy.create_node('bench_ros')
        self.kind, self.raw = executor, raw
        self.ex = make_executor(kind=executor)
        self.ex.add_node(self.node)
        self.Float = Float64MultiArray
        self.pub = self.node.create_publisher(Float64MultiArray, '/tendon_command', QOS_DEFAULT)
        self.poses = []
        # (system time at arrival, the pose's stamp, DDS publication and reception times or
        # NaN), as self.poses
        self.stamps = []
        self.raw_checked = 0       # raw poses compared with the full deserialization
        cb = self._on_pose_info if executor == 'single' else self._on_pose
        self.node.create_subscription(PoseStamped, '/tip_pose', cb, QOS_DEFAULT, raw=raw)

    def _on_pose(self, m: Any, info: Any = None) -> None:
        t_mono, t_wall = time.monotonic(), time.time()
        if self.raw:
            st, p = pose_from_cdr(m)
            if self.raw_checked < 20:                 # the parse against rclpy's own
                full = deserialize_message(m, PoseStamped)
                q, fs = full.pose.position, full.header.stamp
                assert np.array_equal(p, [q.x, q.y, q.z]) and \
                    st == fs.sec + 1e-9 * fs.nanosec, 'raw /tip_pose parse disagrees'
                self.raw_checked += 1
        else:
            q, fs = m.pose.position, m.header.stamp
            st, p = fs.sec + 1e-9 * fs.nanosec, np.array([q.x, q.y, q.z])
        self.poses.append((t_mono, p * 1e3))
        src, rx = (info['source_timestamp'] * 1e-9, info['received_timestamp'] * 1e-9) \
            if info else (math.nan, math.nan)
        self.stamps.append((t_wall, st, src, rx))

    def _on_pose_info(self, m: Any, info: Any) -> None:
        self._on_pose(m, info)

    def spin_for(self, s: float) -> None:
        """Spin the executor for ``s`` seconds."""
        end = time.monotonic() + s
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=max(0.0, min(0.002, end - time.monotonic())))

    def spin_until(self, pred: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``pred()`` holds or ``timeout`` seconds passed; returns ``pred()``."""
        end = time.monotonic() + timeout
        while not pred() and time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.001)
        return pred()

    def send(self, d_mm: ArrayLike) -> float:
        """Publish a tendon command ``d_mm`` (3,) mm; returns the monotonic time it was sent."""
        m = self.Float()
        m.data = [float(v) * 1e-3 for v in d_mm]
        t = time.monotonic()
        self.t_sent_wall = time.time()
        self.pub.publish(m)
        return t

    def set_rate(self, hz: float) -> None:
        """Set the sim node's ``rate_hz``."""
        self.set_param('rate_hz', float(hz))

    def set_param(self, name: str, value: Any) -> None:
        """Set one parameter of ``/sim_node`` through its service (asserts it was accepted)."""
        cli = self.node.create_client(SetParameters, '/sim_node/set_parameters')
        assert cli.wait_for_service(timeout_sec=10)
        f = cli.call_async(SetParameters.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg()]))
        self.spin_until(f.done, 10)
        assert f.result().results[0].successful, f.result()
        self.node.destroy_client(cli)

    def close(self) -> None:
        """Destroy the node and shut rclpy down."""
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def bench_latency(b: Bench, rate: float, samples: int,
                  targets: Sequence[tuple[np.ndarray, np.ndarray]],
                  cpu: Callable[[], float] | None = None) -> dict:
    """Command-to-matching-pose latency at ``rate``; each split by the pose's stamp.

    ``to_tick_ms``: publishing the command to the start of the tick that solved it (the pose's
    stamp: transport and the sim's executor); ``tick_to_rx_ms``: from there to the pose's
    arrival here (solve, message, transport, this process's executor). With the single-threaded
    bench also ``tick_to_publish`` (to Fast DDS's publication time of the pose: the sim's work
    before ``publish``), ``dds`` (publication to reception) and ``bench_executor`` (reception to
    this process's callback). ``cpu``: a callable
    giving the sim process's CPU seconds; the row then has its CPU time per published pose.
    """
    (dA, tipA), (dB, tipB) = targets
    b.set_rate(rate)
    b.send(dA)
    b.spin_until(lambda: b.poses and np.linalg.norm(b.poses[-1][1] - tipA) < 1e-3, 5)
    b.spin_for(0.3)
    t_pose0 = len(b.poses)
    t_rate0 = time.monotonic()
    cpu0 = cpu() if cpu else None
    bench_cpu0 = time.process_time()
    lat, to_tick, to_rx, misses = [], [], [], 0
    to_pub, dds, bench_ex = [], [], []
    cur = 'A'
    for _ in range(samples):
        d, tip = (dB, tipB) if cur == 'A' else (dA, tipA)
        cur = 'B' if cur == 'A' else 'A'
        b.spin_for(random.uniform(0.5, 1.5) / rate)        # random phase within the tick
        n0 = len(b.poses)
        t_sent = b.send(d)
        t_sent_wall = b.t_sent_wall
        ok = b.spin_until(lambda tip=tip, n0=n0: any(np.linalg.norm(p - tip) < 1e-3
                                                     for _, p in b.poses[n0:]), 1.0)
        if not ok:
            misses += 1
            continue
        k = next(i for i in range(n0, len(b.poses)) if np.linalg.norm(b.poses[i][1] - tip) < 1e-3)
        lat.append(b.poses[k][0] - t_sent)
        rx_wall, stamp, src, rx_dds = b.stamps[k]
        to_tick.append(stamp - t_sent_wall)
        to_rx.append(rx_wall - stamp)
        if math.isfinite(src):
            to_pub.append(src - stamp)
            dds.append(rx_dds - src)
            bench_ex.append(rx_wall - rx_dds)
    dt = time.monotonic() - t_rate0
    n_poses = len(b.poses) - t_pose0
    row = {'rate_hz': rate, 'latency_ms': stats(np.array(lat) * 1e3), 'missed': misses,
           'samples_ms': [round(x * 1e3, 3) for x in lat],
           'tip_pose_rate_hz': n_poses / dt,
           'split_ms': {'to_tick': stats(np.array(to_tick) * 1e3),
                        'tick_to_rx': stats(np.array(to_rx) * 1e3)},
           'bench': {'executor': b.kind, 'raw': b.raw,
                     'cpu_share_of_a_core': (time.process_time() - bench_cpu0) / dt}}
    if to_pub:      # the single-threaded bench: Fast DDS's publication and reception times
        row['split_ms'].update(tick_to_publish=stats(np.array(to_pub) * 1e3),
                               dds=stats(np.array(dds) * 1e3),
                               bench_executor=stats(np.array(bench_ex) * 1e3))
    if cpu:
        c = cpu() - cpu0
        row['sim_cpu'] = {'ms_per_pose': 1e3 * c / max(1, n_poses), 'share_of_a_core': c / dt}
    return row


def bench_sustained(b: Bench, rate: float, seconds: float) -> dict:
    """A command stream at ``rate`` for ``seconds``: commands and poses per second received."""
    b.set_rate(rate)
    b.spin_for(0.3)
    n0, t0 = len(b.poses), time.monotonic()
    d = np.array([20.0, 5.0, 0.0])
    sent = 0
    next_t = t0
    rng = np.random.default_rng(1)
    while time.monotonic() - t0 < seconds:
        now = time.monotonic()
        if now >= next_t:
            d = np.clip(d + rng.uniform(-0.5, 0.5, 3), 0.0, 80.0)
            b.send(d)
            sent += 1
            next_t += 1.0 / rate
        b.ex.spin_once(timeout_sec=max(0.0, min(0.002, next_t - time.monotonic())))
    dt = time.monotonic() - t0
    tips = [p for _, p in b.poses[n0:]]
    moved = sum(1 for a, c in zip(tips, tips[1:]) if np.linalg.norm(c - a) > 1e-9)
    return {'rate_hz': rate, 'seconds': dt, 'commands_per_s': sent / dt,
            'tip_pose_rate_hz': len(tips) / dt,
            'fraction_of_poses_moved': moved / max(1, len(tips) - 1)}


def cap_wait_model(rate: float, interval: float, n: int = 20000, solve_s: float = 1e-3) -> dict:
    """The wait for the timer of the bench's command stream under a cap, without ROS or load.

    Commands 0.5-1.5 periods apart (after the previous pose, ``solve_s`` later), each solved on
    arrival when :class:`ImmediateTicks` allows it, else at the next timer tick (the timer
    restarts at every tick run on arrival): the part of the latency the cap decides.
    """
    from origami_ros.node_support.immediate_tick import ImmediateTicks  # noqa: PLC0415

    P = 1.0 / rate
    rng = np.random.default_rng(0)
    gate, t, last_tick, waits = ImmediateTicks(), 0.0, 0.0, []
    for _ in range(n):
        t += rng.uniform(0.5, 1.5) * P
        while last_tick + P <= t:              # timer ticks since the last tick
            last_tick += P
        if gate.allow(t, P, interval):
            waits.append(0.0)
            last_tick = t
        else:
            waits.append(last_tick + P - t)
            last_tick += P
        t += waits[-1] + solve_s
    w = np.array(waits) * 1e3
    return {'rate_hz': rate, 'immediate_min_interval': interval,
            'share_waiting': float(np.mean(w > 0)), 'wait_ms': stats(w)}


def proc_cpu_s(pid: int) -> float:
    """CPU seconds (user + system, all threads) of process ``pid`` so far (Linux /proc)."""
    f = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(f[11]) + int(f[12])) / os.sysconf('SC_CLK_TCK')


#: ``sim_node``'s task in the latency runs (``--sim-task``; empty: none, no obstacles)
SIM_TASK = {'task': ''}


def start_sim(root: Path, env: dict, executor: str = '') -> tuple[subprocess.Popen, str]:
    """``sim_node`` of the checkout at ``root`` (50 Hz, no markers, joints at STIFFNESS).

    ``executor``: its ``ORIGAMI_EXECUTOR`` (``single``, ``events``; empty: the default); the
    task (its obstacles, checked every tick) is ``SIM_TASK``'s.
    """
    log = tempfile.NamedTemporaryFile(prefix='bench_sim-', suffix='.log', delete=False)
    task = ['-p', f'task:={SIM_TASK["task"]}'] if SIM_TASK['task'] else []
    sim = subprocess.Popen([sys.executable, '-m', 'origami_ros.nodes.sim_node', '--ros-args',
                            '-p', 'rate_hz:=50.0', '-p', 'marker_rate_hz:=0.0',
                            '-p', f'initial_stiffness:=[{STIFFNESS}]', *task],
                           env=dict(env, PYTHONPATH=str(root), ORIGAMI_EXECUTOR=executor),
                           stdout=log,
                           stderr=subprocess.STDOUT, cwd=str(root))
    return sim, log.name


def stop(proc: subprocess.Popen) -> None:
    """Stop a process with SIGINT, killing it after 10 s."""
    proc.send_signal(2)
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


def start_trainings(n: int, env: dict) -> list[subprocess.Popen]:
    """``n`` PPO + co-optimisation trainings (``origami-train``) beside the benchmark."""
    procs = []
    for k in range(n):
        out = tempfile.mkdtemp(prefix=f'bench_ros_train{k}-')
        procs.append(subprocess.Popen(
            [sys.executable, '-m', 'origami_ros.cli.train', '--task', 'one_obstacle',
             '--design', 'coopt_mb', '--timesteps', '100000000', '--seed', str(k), '--out', out,
             '--no-progress'], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            cwd=str(ROOT)))
    return procs


def ros_benchmarks(samples: int, seconds: float, ab_root: Path | None = None, rounds: int = 1,
                   older_cap: bool = False, executor: str = '', ab_executor: str = '',
                   bench: str = 'events', ab_bench: str = '', raw: bool = True) -> dict:
    """Latency (both rates) and the sustained rate against ``sim_node`` processes.

    With ``ab_root`` (another checkout), ``ab_executor`` (this checkout's ``sim_node`` on
    another executor) or ``ab_bench`` (the bench's receiver on another executor, the same
    ``sim_node``) the two sides are measured in alternating rounds (``rounds`` each), so the
    machine's load is the same for both; ``executor``: this one's ``ORIGAMI_EXECUTOR``;
    ``bench``, ``raw``: the receiver (:class:`Bench`).
    """
    domain = int(os.environ.get('ROS_DOMAIN_ID', random.randint(100, 229)))
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env = dict(os.environ, OMP_NUM_THREADS='1', PYTHONUNBUFFERED='1')
    fm = ForwardModel(5)
    S = np.full(15, STIFFNESS)
    targets = []
    for d in (np.array([10.0, 0.0, 0.0]), np.array([0.0, 25.0, 0.0])):
        targets.append((d, fm.solve(d, S).tip_position))
    sep = float(np.linalg.norm(targets[0][1] - targets[1][1]))
    assert sep > 10.0, f'latency targets too close ({sep:.2f} mm)'
    sides = [('latency', ROOT, executor, bench)]
    ab = bool(ab_root or ab_executor or ab_bench)
    if ab:
        sides.append(('latency_ab', Path(ab_root or ROOT).resolve(), ab_executor or executor,
                      ab_bench or bench))
    out: dict = {key: [] for key, _, _, _ in sides}
    if older_cap:
        out['latency_older_cap'] = []
    out['executor'] = executor or 'the node default (sim_node: events)'
    out['bench_receiver'] = {'executor': bench, 'raw': raw}
    if ab:
        out['ab_root'] = {'root': str(sides[1][1]), 'commit': _commit(sides[1][1]),
                          'executor': sides[1][2] or 'the node default',
                          'bench_executor': sides[1][3], 'this_commit': _commit(ROOT),
                          'rounds': rounds}
    for rnd in range(rounds):
        for key, root, kind, bkind in (sides if rnd % 2 == 0 else sides[::-1]):
            sim, log = start_sim(root, env, kind)
            b = Bench(domain, bkind, raw)
            try:
                assert b.spin_until(lambda b=b: len(b.poses) > 5, 300), Path(log).read_text()
                cpu = functools.partial(proc_cpu_s, sim.pid)
                caps = [(key, 0.5)] + ([('latency_older_cap', 1.0)] if older_cap and
                                       key == 'latency' else [])
                for r in (50.0, 100.0):
                    for k2, interval in caps:
                        b.set_param('immediate_min_interval', interval)
                        row = bench_latency(b, r, samples, targets, cpu)
                        row.update(immediate_min_interval=interval, round=rnd,
                                   loadavg=os.getloadavg())
                        out[k2].append(row)
                if key == 'latency' and rnd == rounds - 1:
                    out['sustained'] = bench_sustained(b, 100.0, seconds)
            finally:
                stop(sim)
                b.close()
    return out


def _commit(root: str | Path) -> str:
    try:
        return subprocess.run(['git', '-C', str(root), 'rev-parse', '--short', 'HEAD'],
                              capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ''


def pooled(rows: list[dict]) -> dict:
    """The latency rows of one kind pooled per rate (median, p95, max over every sample)."""
    out = {}
    for r in rows:
        out.setdefault(int(r['rate_hz']), []).append(r)
    return {hz: {'latency_ms': stats([v for x in rs for v in x['samples_ms']]),
                 'latency_ms_medians': [x['latency_ms'].get('median') for x in rs],
                 'latency_ms_p95s': [x['latency_ms'].get('p95') for x in rs],
                 'latency_ms_max': max(x['latency_ms'].get('max', 0.0) for x in rs),
                 'sim_cpu_ms_per_pose': [x.get('sim_cpu', {}).get('ms_per_pose') for x in rs]}
            for hz, rs in out.items()}


class EmulatedStartError(AssertionError):
    """The emulated stack latched a fault before its first poses (the message: its log)."""


def bench_emulated_tries(samples: int, stages: bool = False, tries: int = 3) -> dict:
    """:func:`bench_emulated`, started again (``tries`` times at most) on a fault at start.

    Seen here at load 5-10: ``servo_reboot`` while homing (a goal register that reads one
    homing step behind what was written), in 4 of 6 starts with ``stages`` and 0 of 3 without
    (``docs/performance.md``, *ROS latency*); the cause is not established. The faults of each
    failed start are kept (``failed_starts``).
    """
    failed = []
    for _ in range(tries):
        try:
            res = bench_emulated(samples, stages)
            res['failed_starts'] = failed
            return res
        except EmulatedStartError as e:
            failed.append({'loadavg': os.getloadavg(), 'faults': [
                x[:300] for x in str(e).splitlines() if 'FAULT' in x][:2]})
    raise AssertionError(f'the emulated stack latched a fault on each of {tries} starts: '
                         f'{failed}')


#: the emulated motors' top speed, mm/s of tendon (emulators/servo_bus.py: XM430-W350, 12 V)
EMULATED_MOTOR_MM_S = 48.0


def bench_emulated(samples: int, stages: bool = False) -> dict:
    """Command-to-pose latency through the hardware backend on the device emulators, by stage.

    ``device_emulators`` and ``hardware_node`` (50 Hz, the emulated settings of
    ``config/bringup.yaml``) in their own processes; the joints heated soft (75 degC), the
    tendons homed. The arm's settled tip for each of two commands is taken first (the tracker's:
    the homed zero is not exactly the model's), then each latency is the time from publishing the
    command to the first ``/tip_pose`` within 0.5 mm of that command's settled tip.

    The chain of each sample, from the same publication (first arrivals here, ms):
    ``command_read_back`` (the new goal in ``/joint_states``' commands, i.e. the goal register
    read back: transport, the device thread woken, the sync write, the next sync read),
    ``motors_there`` (the measured displacements within 0.1 mm of their settled values: the
    motors' travel at their speed), ``tracker_there`` (the emulated tracker's pose within 0.5 mm
    of its settled one) and ``tip_pose`` (the latency). ``remaining_travel_mm``: how far the
    farthest motor still had to go when the command was sent (the previous steps' travel not
    yet done), and ``travel_at_top_speed_ms`` that at the motors' top speed. With ``stages``,
    ``period_ms``: the device period by stage, timed in the node's process
    (``benchmarks/_hw_stage_probe.py`` runs the node).
    """
    import yaml  # noqa: PLC0415
    from sensor_msgs.msg import JointState  # noqa: PLC0415

    from origami_ros.cli.backends import emulated_hardware_dict  # noqa: PLC0415
    from origami_ros.locate import config_dir  # noqa: PLC0415

    domain = int(os.environ['ROS_DOMAIN_ID'])
    tmp = Path(tempfile.mkdtemp(prefix='bench_emulated-'))
    stage_file = tmp / 'stages.json'
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS='1', PYTHONUNBUFFERED='1',
               ORIGAMI_STAGE_TIMES=str(stage_file))
    hw_dict = emulated_hardware_dict()
    (tmp / 'hardware.yaml').write_text(yaml.safe_dump(hw_dict))
    tracker_topic = '/' + str((hw_dict.get('tracker') or {}).get('topic', 'tracker/tip_pose'))
    procs = [subprocess.Popen([sys.executable, '-m', 'origami_ros.nodes.device_emulators',
                               '--ros-args', '-p', f'directory:={tmp}', '-p', 'tau:=0.1',
                               '-p', f'hardware_config:={tmp / "hardware.yaml"}'], env=env,
                              stdout=open(tmp / 'emu.log', 'w'), stderr=subprocess.STDOUT)]
    # hardware_node once the emulators are up (as the bringup does): started together, the
    # node's first periods can meet an emulator still starting, and latch a fault
    end = time.monotonic() + 120.0
    while 'device_emulators: servo bus on' not in (tmp / 'emu.log').read_text() and \
            time.monotonic() < end and procs[0].poll() is None:
        time.sleep(0.2)
    procs.append(subprocess.Popen(
        [sys.executable, *([str(ROOT / 'benchmarks' / '_hw_stage_probe.py')] if stages else
                           ['-m', 'origami_ros.nodes.hardware_node']), '--ros-args',
         '-p', f'arm_config:={config_dir() / "arm" / "nominal.yaml"}',
         '-p', f'hardware_config:={tmp / "hardware.yaml"}', '-p', 'port_wait_s:=120.0',
         '-p', f'servo_port:={tmp / "servo_bus"}', '-p', f'heater_port:={tmp / "heater_board"}',
         '-p', 'marker_rate_hz:=0.0'], env=env, stdout=open(tmp / 'hw.log', 'w'),
        stderr=subprocess.STDOUT))
    b = Bench(domain)
    js: list = []       # (arrival, measured displacement mm (3,), command read back mm (3,))
    trk: list = []      # (arrival, tracker position mm (3,), in the tracker's frame)

    def on_js(m: JointState) -> None:
        pos = np.asarray(m.position, float) * 1e3
        js.append((time.monotonic(), pos[:3], pos[-3:]))

    def on_trk(m: PoseStamped) -> None:
        q = m.pose.position
        trk.append((time.monotonic(), np.array([q.x, q.y, q.z]) * 1e3))

    b.node.create_subscription(JointState, '/joint_states', on_js, QOS_DEFAULT)
    b.node.create_subscription(PoseStamped, tracker_topic, on_trk, QOS_DEFAULT)
    heat = b.node.create_publisher(Float64MultiArray, '/vsj_heater_setpoints', QOS_DEFAULT)

    def first(rows: list, t0: float, ok: Callable[[Any], bool]) -> float:
        return next((r[0] - t0 for r in rows if r[0] >= t0 and ok(r)), math.nan)

    try:
        for _ in range(480):              # up to 240 s; a fault latched while starting: at once
            if b.spin_until(lambda: len(b.poses) > 5, 0.5):
                break
            log = (tmp / 'hw.log').read_text()
            if 'FAULT' in log:
                raise EmulatedStartError(log)
        assert len(b.poses) > 5, (tmp / 'hw.log').read_text()
        for _ in range(20):
            heat.publish(Float64MultiArray(data=[75.0] * 15))
            b.spin_for(0.1)
        b.spin_for(2.0)
        targets = []       # (command, settled tip, settled displacement, settled tracker)
        for d in (np.array([10.0, 0.0, 0.0]), np.array([0.0, 25.0, 0.0])):
            for step in np.linspace(0.0, 1.0, 6)[1:]:         # within the 5 mm step guard
                b.send(targets[-1][0] * (1 - step) + d * step if targets else d * step)
                b.spin_for(0.15)
            b.spin_for(1.0)
            targets.append((d, b.poses[-1][1].copy(), js[-1][1].copy(), trk[-1][1].copy()))
        sep = float(np.linalg.norm(targets[0][1] - targets[1][1]))

        def timed(target: tuple, out: dict) -> None:
            """Send ``target``'s command now; its chain into ``out`` (or a miss)."""
            d, tip, disp, trk_tip = target
            n0 = len(b.poses)
            out['travel'].append(float(np.max(np.abs(disp - js[-1][1]))) if js else math.nan)
            t_sent = b.send(d)
            ok = b.spin_until(lambda: any(np.linalg.norm(p - tip) < 0.5
                                          for _, p in b.poses[n0:]), 1.0)
            if not ok:
                out['missed'] += 1
                return
            lat = next(t for t, p in b.poses[n0:] if np.linalg.norm(p - tip) < 0.5) - t_sent
            b.spin_for(0.02)                         # the /joint_states of the same tick
            out['chain'].append({
                'command_read_back': first(js, t_sent, lambda r: np.all(np.abs(r[2] - d) < 0.1)),
                'motors_there': first(js, t_sent, lambda r: np.all(np.abs(r[1] - disp) < 0.1)),
                'tracker_there': first(trk, t_sent, lambda r: np.linalg.norm(r[1] - trk_tip)
                                       < 0.5),
                'tip_pose': lat})
            del js[:-5], trk[:-5]

        def summary(out: dict) -> dict:
            ch, travel_a = out['chain'], np.array(out['travel'])
            return {'latency_ms': stats(np.array([c['tip_pose'] for c in ch]) * 1e3),
                    'missed': out['missed'],
                    'chain_ms': {k: stats(np.array([c[k] for c in ch if math.isfinite(c[k])])
                                          * 1e3) for k in (ch[0] if ch else {})},
                    'remaining_travel_mm': stats(travel_a),
                    'travel_at_top_speed_ms': stats(travel_a / EMULATED_MOTOR_MM_S * 1e3)}

        moves: dict = {'chain': [], 'travel': [], 'missed': 0}
        cur = 1
        for _ in range(samples):
            # between the two targets in steps the guard allows: time only the last step
            a, tgt = targets[cur], targets[1 - cur]
            cur = 1 - cur
            for step in np.linspace(0.0, 1.0, 6)[1:-1]:
                b.send(a[0] * (1 - step) + tgt[0] * step)
                b.spin_for(0.06)
            b.spin_for(random.uniform(0.5, 1.5) / 50.0)
            timed(tgt, moves)
        # from rest, 2 mm on one tendon (about 40 ms of travel): the software's share
        base = targets[1 - cur]
        d2 = base[0] + 2.0 * (np.arange(3) == np.argmax(base[0]))    # the taut tendon
        b.send(d2)
        b.spin_for(1.5)
        near = (d2, b.poses[-1][1].copy(), js[-1][1].copy(), trk[-1][1].copy())
        rest: dict = {'chain': [], 'travel': [], 'missed': 0}
        for k in range(max(4, samples // 2)):
            b.spin_for(0.6 + random.uniform(0.0, 1.0) / 50.0)
            timed(base if k % 2 else near, rest)
        res = {'backend': 'emulated', 'rate_hz': 50.0, **summary(moves),
               'targets_separation_mm': sep,
               'from_rest_2mm': {**summary(rest), 'targets_separation_mm': float(
                   np.linalg.norm(near[1] - base[1]))},
                'loadavg': os.getloadavg(),
                'note': 'the last step (2 or 5 mm) of a 10 or 25 mm move in five steps 60 ms '
                        'apart (the 5 mm step guard), tip from the emulated tracker at 50 Hz'}
    finally:
        b.close()
        for p in reversed(procs):
            p.send_signal(2)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
    # written by the node's process at its exit (the whole run: homing and heating included)
    times = json.loads(stage_file.read_text()) if stage_file.exists() else {}
    res['period_ms'] = {k: stats(v) for k, v in times.items()}
    return res


# ------------------------------------------------------------------------------------------
# policy inference
# ------------------------------------------------------------------------------------------

def find_checkpoint(arg: str | None) -> Path | None:
    """The checkpoint to time: ``arg``, else the default one, else a test run's; or None."""
    if arg:
        return Path(arg)
    p = default_checkpoint()
    if p is not None:
        return p
    cands = sorted(glob.glob(os.path.join(tempfile.gettempdir(),
                                          'origami_ros_test_ckpt_*', 'one_obstacle_S4')))
    return Path(cands[-1]) if cands else None


def bench_policy(ckpt: Path, n: int) -> dict:
    """Policy inference and ``PolicyController`` tick times (ms) over ``n`` calls."""
    torch.set_num_threads(1)
    pol = load_policy(ckpt, n_modules=5)
    task = load_task(pol.task, 5)
    core = ReachCore(task, 1)
    core.set_stiffness(pol.stiffness[None])
    core.reset()
    obs = []
    for _ in range(task.max_steps):
        o = core.observation()[0]
        obs.append(o)
        core.step(pol.act(o)[None])
    for o in obs[:10]:
        pol.act(o)                                    # warm-up
    t = []
    for k in range(n):
        o = obs[k % len(obs)]
        t0 = time.perf_counter()
        pol.act(o)
        t.append(time.perf_counter() - t0)
    ctl = PolicyController(act=pol.act, build_obs=build_observation, n_modules=5,
                           goal_mm=task.goal, b_ini=ModelParams.from_config().b_ini,
                           max_steps=0, wait_updates=0)
    ts = []
    for _ in range(n):
        now = time.monotonic()
        ctl.set_applied(ctl.d_cmd, now)           # an arm that applies every command at once
        ctl.set_joint_states(np.zeros((5, 3)), now)
        ctl.set_stiffness(pol.stiffness, now)
        ctl.set_tip([0.0, 0.0, 189.0], now)
        t0 = time.perf_counter()
        ctl.tick(now, True)
        ts.append(time.perf_counter() - t0)
    return {'checkpoint': str(ckpt), 'act_ms': stats(np.array(t) * 1e3),
            'controller_step_ms': stats(np.array(ts) * 1e3)}


# ------------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> int:
    """Run the benchmark (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='out/bench_ros.json')
    ap.add_argument('--checkpoint', default=None)
    ap.add_argument('--samples', type=int, default=150, help='latency samples per rate')
    ap.add_argument('--ticks', type=int, default=300, help='sim ticks timed in process')
    ap.add_argument('--sustain-s', type=float, default=4.0)
    ap.add_argument('--callback-blocks', type=int, default=10,
                    help='blocks of 50 commands per side of the in-process callback A/B')
    ap.add_argument('--emulated-samples', type=int, default=60,
                    help='latency samples through the emulated hardware (0: skip)')
    ap.add_argument('--emulated-stages', action='store_true',
                    help="time hardware_node's device period by stage (in its process: "
                         "benchmarks/_hw_stage_probe.py)")
    ap.add_argument('--skip-policy', action='store_true', help='no policy-inference section')
    ap.add_argument('--emulated-only', action='store_true',
                    help='only the latency through the emulated hardware')
    ap.add_argument('--ab-root', default=None, metavar='DIR',
                    help='another checkout (e.g. a git worktree of an older commit): its '
                         'sim_node and this one measured in alternating rounds')
    ap.add_argument('--sim-executor', default='', choices=['', 'single', 'events'],
                    help="sim_node's executor (ORIGAMI_EXECUTOR; default: the node's, events)")
    ap.add_argument('--ab-executor', default='', choices=['', 'single', 'events'],
                    help="this checkout's sim_node on this executor as the A/B's other side")
    ap.add_argument('--bench-executor', default='events', choices=list(BENCH_EXECUTORS),
                    help="the bench receiver's executor (events: the C++ one, the default; "
                         "single: also splits the latency by Fast DDS's own times)")
    ap.add_argument('--ab-bench-executor', default='', choices=['', *BENCH_EXECUTORS],
                    help="the bench receiver on this executor as the A/B's other side (the "
                         "instrument's own share, the same sim_node)")
    ap.add_argument('--bench-deserialize', action='store_true',
                    help='deserialize every /tip_pose (default: a raw subscription that reads '
                         'the stamp and position only)')
    ap.add_argument('--sim-task', default='',
                    help="sim_node's task in the latency runs (e.g. one_obstacle: its obstacles "
                         "are checked every tick; default: none)")
    ap.add_argument('--rounds', type=int, default=1,
                    help='latency rounds (per sim_node with --ab-root), pooled per rate')
    ap.add_argument('--older-cap', action='store_true',
                    help='also the older cap on ticks on arrival (immediate_min_interval 1.0)')
    ap.add_argument('--with-trainings', type=int, default=0, metavar='N',
                    help='run N origami-train trainings beside the benchmark (issue 25: 2)')
    ap.add_argument('--cap-model-only', action='store_true',
                    help='only the wait-for-the-timer model of the caps (no ROS, no load)')
    args = ap.parse_args(argv)
    random.seed(0)
    SIM_TASK['task'] = args.sim_task
    if args.cap_model_only:
        write_report({'command': ' '.join(['python', 'benchmarks/bench_ros.py',
                                           *(argv if argv is not None else sys.argv[1:])]),
                      'cap_wait_model': [cap_wait_model(r, i) for r in (50.0, 100.0)
                                         for i in (1.0, 0.5)]}, args.out)
        return 0
    os.environ.setdefault('OMP_NUM_THREADS', '1')

    res = {'command': ' '.join(['python', 'benchmarks/bench_ros.py',
                                *(argv if argv is not None else sys.argv[1:])]),
           'machine': {'cpus': os.cpu_count(), 'cpu_model': cpu_model(),
                       'loadavg_start': os.getloadavg(), 'python': platform.python_version(),
                       'note': 'shared machine; other jobs may be running'}}
    if args.emulated_only:
        os.environ.setdefault('ROS_DOMAIN_ID', str(random.randint(100, 229)))
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        res['latency_emulated'] = bench_emulated_tries(max(1, args.emulated_samples),
                                                       args.emulated_stages)
        res['machine']['loadavg_end'] = os.getloadavg()
        print(json.dumps(res['latency_emulated'], indent=1))
        write_report(res, args.out)
        return 0
    res['cap_wait_model'] = [cap_wait_model(r, i) for r in (50.0, 100.0) for i in (1.0, 0.5)]
    trainings = start_trainings(args.with_trainings, dict(os.environ, OMP_NUM_THREADS='1'))
    try:
        if trainings:
            res['machine']['trainings_beside'] = args.with_trainings
            time.sleep(20.0)                       # past the trainings' start-up
            res['machine']['loadavg_trainings_started'] = os.getloadavg()
        res['sim_tick'] = bench_sim_tick(args.ticks)
        res['callback_cpu_ab'] = bench_callback_ab(args.callback_blocks)
        res['tip_first_ab'] = bench_tip_first_ab(args.callback_blocks)
        res.update(ros_benchmarks(args.samples, args.sustain_s, args.ab_root,
                                  max(1, args.rounds), args.older_cap, args.sim_executor,
                                  args.ab_executor, args.bench_executor,
                                  args.ab_bench_executor, not args.bench_deserialize))
        res['latency_pooled'] = pooled(res['latency'])
        if 'latency_ab' in res:
            res['latency_ab_pooled'] = pooled(res['latency_ab'])
        write_report(res, args.out)    # partial results first: the emulated stack may fail
        if args.emulated_samples > 0:
            try:
                res['latency_emulated'] = bench_emulated_tries(args.emulated_samples,
                                                               args.emulated_stages)
            except AssertionError as e:     # the emulated stack never published a tip pose
                lines = [x for x in str(e).splitlines() if 'FAULT' in x or 'ERROR' in x]
                res['latency_emulated'] = {'error': 'no /tip_pose from hardware_node within '
                                                    '240 s', 'log_faults': lines[:5],
                                           'loadavg': os.getloadavg()}
    finally:
        for t in trainings:
            stop(t)
    ck = find_checkpoint(args.checkpoint)
    res['policy'] = bench_policy(ck, 300) if ck and not args.skip_policy else \
        {'skipped': 'no checkpoint found' if not ck else '--skip-policy'}
    res['machine']['loadavg_end'] = os.getloadavg()

    lat = res['latency_pooled']
    sus = res['sustained']
    res['targets'] = {
        'sustained_100hz': sus['tip_pose_rate_hz'] >= 0.99 * 100.0,
        'median_latency_below_10ms_at_100hz': lat[100]['latency_ms'].get('median', 1e9) < 10.0,
        'median_latency_below_10ms_at_50hz': lat[50]['latency_ms'].get('median', 1e9) < 10.0,
    }
    p95_max = 10.0 if args.with_trainings else 5.0     # issue 25: < 10 ms beside two trainings
    for hz in (100, 50):
        res['targets'][f'p95_latency_below_{p95_max:g}ms_at_{hz}hz'] = \
            lat[hz]['latency_ms'].get('p95', 1e9) < p95_max

    rows = []
    for k, v in res['sim_tick'].items():
        s = v['tick_ms'] if 'tick_ms' in v else v
        rows.append((f'sim tick ({k})' if 'tick_ms' in v else k, s))
    for k in ('now', 'former'):
        rows.append((f'callback CPU on arrival ({k})', res['callback_cpu_ab'][k]))
    for k in ('now', 'tip_last'):
        rows.append((f'callback entry->/tip_pose publish ({k})',
                     res['tip_first_ab'][k]['to_tip_publish_ms']))
    for r in res['latency']:
        rows.append((f'cmd->/tip_pose latency @ {r["rate_hz"]:g} Hz', r['latency_ms']))
    for hz, r in res['latency_pooled'].items():
        rows.append((f'  pooled, {len(r["latency_ms_medians"])} round(s) @ {hz} Hz',
                     r['latency_ms']))
    for hz, r in res.get('latency_ab_pooled', {}).items():
        ab = res['ab_root']
        name = f'  A/B {ab["commit"]} {ab["executor"]}/{ab["bench_executor"]}, pooled @ {hz} Hz'
        rows.append((name,
                     r['latency_ms']))
    for r in res.get('latency_older_cap', []):
        rows.append((f'  older cap (1 period) @ {r["rate_hz"]:g} Hz', r['latency_ms']))
    if 'latency_ms' in res.get('latency_emulated', {}):
        em = res['latency_emulated']
        rows.append(('cmd->/tip_pose, emulated hardware 50 Hz', em['latency_ms']))
        for k, v in em.get('chain_ms', {}).items():
            rows.append((f'  emulated chain: {k}', v))
        rows.append(('  emulated: travel left at top speed', em['travel_at_top_speed_ms']))
        for k, v in em.get('period_ms', {}).items():
            rows.append((f'  emulated period: {k}', v))
    if 'act_ms' in res['policy']:
        rows.append(('policy act()', res['policy']['act_ms']))
        rows.append(('policy controller step', res['policy']['controller_step_ms']))
    print(f'{"quantity":<40} {"median ms":>10} {"p95 ms":>9} {"max ms":>9} {"n":>6}')
    for name, s in rows:
        nan = float('nan')
        print(f'{name:<40} {s.get("median", nan):10.3f} {s.get("p95", nan):9.3f} '
              f'{s.get("max", nan):9.3f} {s.get("n", 0):6d}')
    for key in ('latency', 'latency_ab'):
        for r in res.get(key, []):
            print(f'{key} round {r["round"]} @ {r["rate_hz"]:g} Hz: /tip_pose at '
                  f'{r["tip_pose_rate_hz"]:.1f} Hz, missed {r["missed"]}, median '
                  f'{r["latency_ms"].get("median", float("nan")):.2f} ms = to tick '
                  f'{r["split_ms"]["to_tick"].get("median", float("nan")):.2f} + tick to rx '
                  f'{r["split_ms"]["tick_to_rx"].get("median", float("nan")):.2f}'
                  + (' (to publish {:.2f}, DDS {:.2f}, bench executor {:.2f})'.format(
                      *(r['split_ms'][k]['median'] for k in ('tick_to_publish', 'dds',
                                                            'bench_executor')))
                     if 'dds' in r['split_ms'] else '')
                  + f'; bench {r["bench"]["executor"]} '
                  f'({100 * r["bench"].get("cpu_share_of_a_core", math.nan):.0f}% CPU); sim CPU '
                  f'{r["sim_cpu"]["ms_per_pose"]:.2f} ms/pose, load {r["loadavg"][0]:.1f}')
    print(f'sustained: {sus["tip_pose_rate_hz"]:.1f} Hz /tip_pose with a new command every '
          f'{1e3 / sus["rate_hz"]:.0f} ms ({sus["commands_per_s"]:.1f}/s), '
          f'{100 * sus["fraction_of_poses_moved"]:.0f}% of poses moved')
    print('targets:', json.dumps(res['targets']))
    print(f'machine: {res["machine"]["cpus"]} CPUs ({res["machine"]["cpu_model"]}), load '
          f'{res["machine"]["loadavg_start"][0]:.1f} -> {res["machine"]["loadavg_end"][0]:.1f}; '
          f'shared with other jobs')
    write_report(res, args.out)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
