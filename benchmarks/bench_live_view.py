#!/usr/bin/env python3
"""Does the live view load the simulator? The sim tick with and without ``live_view`` running.

    python benchmarks/bench_live_view.py [--out out/bench_live_view.json] [--blocks 4]
                                         [--ticks 250]

A ``SimNode`` runs in this process, ticked at its 50 Hz pace with the command changing every tick
like a policy (5 mm random steps; joints at stiffness 1.0 so the arm moves); every
``SimNode._tick`` (heater lag, warm-started solve, publishing every topic) is timed. Blocks of
``--ticks`` ticks alternate between

* **without**: no other node;
* **subscriber**: a bare rclpy process subscribed to the topics ``live_view`` takes, with no-op
  callbacks (what any subscriber, e.g. ``ros2 topic echo``, costs the publishing sim);
* **with**: a ``live_view`` process (default parameters, 10 Hz scene) subscribed to the sim's
  topics, and a Foxglove WebSocket client process subscribed to every channel it serves (so the
  scene is built, encoded and sent).

Alternating blocks (without, subscriber, with, without, ...) cancel slow drifts of the shared
machine's load.
Reported: tick time (wall clock, and the CPU time of the ticking thread, which preemption by
other processes does not inflate) median / p95 per condition and their ratio, the tick period
jitter (time
between tick starts minus 20 ms), the CPU time ``live_view`` used (of one core), and the
messages the client received. Prints a table and writes JSON (machine recorded).
"""
from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rclpy
import rclpy.executors
from rclpy.parameter import Parameter

from origami_ros.nodes.sim_node import SimNode

from _report import cpu_model, write_report

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 50.0
STIFFNESS = 1.0

CLIENT = r'''
import json, sys, time
from websockets.sync.client import connect
n = 0
with connect(sys.argv[1], subprotocols=['foxglove.sdk.v1'], open_timeout=20) as ws:
    chans, t_end = {}, time.monotonic() + float(sys.argv[2])
    while time.monotonic() < t_end:
        try:
            m = ws.recv(timeout=0.5)
        except TimeoutError:
            continue
        if isinstance(m, str):
            m = json.loads(m)
            if m['op'] == 'advertise':
                new = [c for c in m['channels'] if c['id'] not in chans]
                for c in new:
                    chans[c['id']] = c
                ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [
                    {'id': c['id'], 'channelId': c['id']} for c in new]}))
        else:
            n += 1
print('received', n, flush=True)
'''

# the topics live_view subscribes, with no-op callbacks: what any subscriber costs the sim
SUBSCRIBER = r'''
import rclpy
from rclpy.executors import ExternalShutdownException
from geometry_msgs.msg import PoseArray, PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
rclpy.init()
node = rclpy.create_node('bench_subscriber')
for t, typ in (('plate_poses', PoseArray), ('tip_pose', PoseStamped),
               ('joint_states', JointState), ('vsj_stiffness', Float64MultiArray),
               ('vsj_temperature', Float64MultiArray)):
    node.create_subscription(typ, t, lambda m: None, 10)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
'''


def stats(x: np.ndarray) -> dict:
    """Summary statistics.

    Args:
        x: samples.

    Returns:
        ``{'n', 'median', 'mean', 'p95', 'max'}``.
    """
    a = np.asarray(x, float)
    return {'n': int(a.size), 'median': float(np.median(a)), 'mean': float(a.mean()),
            'p95': float(np.percentile(a, 95)), 'max': float(a.max())}


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process.

    Args:
        pid: process id.

    Returns:
        Seconds.
    """
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def run_block(sim: SimNode, ex: rclpy.executors.Executor, n: int, rng: np.random.Generator,
              d: np.ndarray) -> dict:
    """Tick the sim ``n`` times at its pace.

    Args:
        sim: the node.
        ex: executor to spin between ticks (discovery, QoS traffic).
        n: ticks.
        rng: random steps.
        d: (3,) current command, mm (updated in place).

    Returns:
        ``{'tick_ms': wall-clock, 'tick_cpu_ms': CPU time of this thread, 'jitter_ms'}``.
    """
    period = 1.0 / RATE_HZ
    ticks, cpu, starts = [], [], []
    t_next = time.perf_counter()
    for _ in range(n):
        d[:] = np.clip(d + rng.uniform(-5.0, 5.0, 3), 0.0, 80.0)
        sim.command_mm = d.copy()
        t0, c0 = time.perf_counter(), time.thread_time()
        sim._tick()
        ticks.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
        starts.append(t0)
        t_next += period
        while True:
            left = t_next - time.perf_counter()
            if left <= 0:
                break
            ex.spin_once(timeout_sec=min(left, 0.005))
    jitter = np.diff(starts) - period
    return {'tick_ms': np.array(ticks) * 1e3, 'tick_cpu_ms': np.array(cpu) * 1e3,
            'jitter_ms': np.abs(jitter) * 1e3}


def start_live_view(env: dict, log: Path) -> tuple[subprocess.Popen, int]:
    """Start ``live_view`` on a free port.

    Args:
        env: environment (ROS domain).
        log: output file.

    Returns:
        ``(process, port)``.

    Raises:
        RuntimeError: it did not come up in 120 s.
    """
    f = open(log, 'w')
    p = subprocess.Popen([sys.executable, '-m', 'origami_ros.nodes.live_view', '--ros-args',
                          '-p', 'port:=0', '-p', 'task:=one_obstacle'], env=env, stdout=f,
                         stderr=subprocess.STDOUT, cwd=str(ROOT))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        m = re.search(r'ws://127\.0\.0\.1:(\d+)', log.read_text())
        if m:
            return p, int(m.group(1))
        if p.poll() is not None:
            break
        time.sleep(0.2)
    p.kill()
    raise RuntimeError(f'live_view did not start: {log.read_text()}')


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark.

    Args:
        argv: command line.

    Returns:
        0.
    """
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='out/bench_live_view.json')
    ap.add_argument('--blocks', type=int, default=4, help='blocks per condition')
    ap.add_argument('--ticks', type=int, default=250, help='ticks per block (50 Hz)')
    args = ap.parse_args(argv)
    env = dict(os.environ)
    env.setdefault('ROS_DOMAIN_ID', str(os.getpid() % 100 + 100))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.update({k: env[k] for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE')})
    tmp = Path(tempfile.mkdtemp(prefix='bench_live_view_'))

    rclpy.init(args=['bench_live_view'])
    sim = SimNode(parameter_overrides=[Parameter('initial_stiffness', value=[STIFFNESS]),
                                       Parameter('marker_rate_hz', value=0.0),
                                       Parameter('task', value='one_obstacle')])
    sim._timer.cancel()
    ex = rclpy.executors.SingleThreadedExecutor()
    ex.add_node(sim)
    rng = np.random.default_rng(0)
    d = np.array([20.0, 5.0, 0.0])
    run_block(sim, ex, 50, rng, d)                          # warm up (numba, DDS)
    conds = ('without', 'subscriber', 'with')
    res: dict = {c: {'tick_ms': [], 'tick_cpu_ms': [], 'jitter_ms': []} for c in conds}
    live_cpu, live_wall, received = 0.0, 0.0, 0
    block_s = args.ticks / RATE_HZ
    try:
        for b in range(args.blocks):
            for cond in conds:
                procs, client = [], None
                if cond == 'subscriber':
                    procs.append(subprocess.Popen([sys.executable, '-c', SUBSCRIBER], env=env))
                elif cond == 'with':
                    live, port = start_live_view(env, tmp / f'live_{b}.log')
                    procs.append(live)
                    client = subprocess.Popen(
                        [sys.executable, '-c', CLIENT, f'ws://127.0.0.1:{port}',
                         str(block_s + 8.0)], env=env, stdout=subprocess.PIPE, text=True)
                if procs:
                    run_block(sim, ex, int(3 * RATE_HZ), rng, d)   # discovery, subscriptions
                c0, t0 = (cpu_seconds(procs[0].pid) if procs else 0.0), time.monotonic()
                r = run_block(sim, ex, args.ticks, rng, d)
                if cond == 'with':
                    live_cpu += cpu_seconds(procs[0].pid) - c0
                    live_wall += time.monotonic() - t0
                    out, _ = client.communicate(timeout=60)
                    received += int(out.split()[-1]) if out.strip() else 0
                for p in procs:
                    p.send_signal(2)
                    try:
                        p.wait(20)
                    except subprocess.TimeoutExpired:
                        p.kill()
                        p.wait(5)
                for k in r:
                    res[cond][k].append(r[k])
                print(f'block {b + 1}/{args.blocks} {cond:<10}: tick median '
                      f'{np.median(r["tick_ms"]):.3f} ms, CPU {np.median(r["tick_cpu_ms"]):.3f} '
                      'ms', flush=True)
    finally:
        sim.destroy_node()
        rclpy.try_shutdown()

    report: dict = {'machine': {'cores': os.cpu_count(), 'cpu': cpu_model(),
                                'loadavg_at_end': os.getloadavg()},
                    'rate_hz': RATE_HZ, 'blocks': args.blocks, 'ticks_per_block': args.ticks}
    for cond in conds:
        report[cond] = {k: stats(np.concatenate(v)) for k, v in res[cond].items()}
    for cond in ('subscriber', 'with'):
        for k in ('tick_ms', 'tick_cpu_ms'):
            for q in ('median', 'p95'):
                report[f'{k}_{q}_ratio_{cond}_over_without'] = (report[cond][k][q]
                                                               / report['without'][k][q])
    report['live_view_cpu_fraction_of_one_core'] = live_cpu / live_wall
    report['client_messages_received'] = received
    report['client_messages_per_s'] = received / (args.blocks * (block_s + 8.0))
    print(f'\n{"":<12}{"tick median":>12}{"tick p95":>10}{"CPU median":>12}{"jitter p95":>12}'
          '  (ms)')
    for cond in conds:
        t, c, j = (report[cond][k] for k in ('tick_ms', 'tick_cpu_ms', 'jitter_ms'))
        print(f'{cond:<12}{t["median"]:>12.3f}{t["p95"]:>10.3f}{c["median"]:>12.3f}'
              f'{j["p95"]:>12.3f}')
    print(f'ratio with/without: median {report["tick_ms_median_ratio_with_over_without"]:.3f}, '
          f'CPU median {report["tick_cpu_ms_median_ratio_with_over_without"]:.3f}; a bare '
          f'subscriber: median {report["tick_ms_median_ratio_subscriber_over_without"]:.3f}, CPU '
          f'{report["tick_cpu_ms_median_ratio_subscriber_over_without"]:.3f}; live_view used '
          f'{100 * report["live_view_cpu_fraction_of_one_core"]:.1f} % of a core; the client '
          f'received {received} messages')
    write_report(report, args.out)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
