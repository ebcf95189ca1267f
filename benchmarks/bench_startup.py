"""Start-up times: CLI ``--help`` / a bad argument, and each node to its "ready" line.

    python benchmarks/bench_startup.py [--repeat 3] [--src DIR] [--out docs/startup.json]

For every command, the wall time from ``Popen`` to (CLIs) the process's exit, or (nodes) its
first output line and its line ending in ``ready`` (the node's one start-up line), and for
``policy_node`` its later ``command guard loaded`` line (the guard's model kernels load in a
thread after the node is ready; no policy step runs before); a node is then stopped with
SIGINT. Also records every ``WARN`` / ``ERROR`` line a node printed before it was
ready (a normal start has none). ``--src DIR`` runs another source tree (``PYTHONPATH=DIR``),
e.g. an older commit unpacked with ``git archive``, for a before/after comparison on the same
machine. Each node runs alone on its own ROS domain (``ROS_DOMAIN_ID`` from the environment, or
77), with the shipped checkpoints; medians of ``--repeat`` runs. The machine's load matters:
compare numbers of one run only.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CLIS = {
    'origami-reach --help': ['origami_ros.cli.reach', '--help'],
    'origami-reach bad goal': ['origami_ros.cli.reach', '--task', 'one_obstacle',
                               '--goal', '1,2'],
    'origami-bringup --help': ['origami_ros.cli.bringup', '--help'],
    'origami-bringup bad goals': ['origami_ros.cli.bringup', '--goals', '1,2'],
}
NODES = {
    'sim_node': ['origami_ros.nodes.sim_node'],
    'stiffness_scheduler': ['origami_ros.nodes.stiffness_scheduler', '--ros-args', '-p',
                            'design_file:=checkpoints/one_obstacle/coopt'],
    'policy_node': ['origami_ros.nodes.policy_node'],
    'policy_node (any goal)': ['origami_ros.nodes.policy_node', '--ros-args', '-p',
                               'checkpoint:=checkpoints/one_obstacle/any_goal'],
    'episode_recorder': ['origami_ros.nodes.episode_recorder', '--ros-args', '-p',
                         'output_dir:=/tmp/bench_startup_episodes'],
}


def _env(src: Path) -> dict:
    env = dict(os.environ)
    env['PYTHONPATH'] = str(src)
    env.setdefault('ROS_DOMAIN_ID', '77')
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    env.setdefault('OMP_NUM_THREADS', '1')
    return env


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _proc_cpu(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) a live process has used so far."""
    try:
        f = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return None
    return (int(f[11]) + int(f[12])) / os.sysconf('SC_CLK_TCK')


def time_cli(args: Sequence[str], src: Path) -> tuple[float, float]:
    """(wall s, CPU s) of one CLI run to its exit."""
    c0, t0 = _children_cpu(), time.perf_counter()
    subprocess.run([sys.executable, '-m', *args], cwd=src, env=_env(src),
                   capture_output=True, timeout=120)
    return time.perf_counter() - t0, _children_cpu() - c0


def time_node(args: Sequence[str], src: Path, timeout: float = 120.0) -> dict:
    """Seconds to the node's first output line and to its "ready" line; warnings; ready lines.

    After the first line the node has 10 s more to say ``ready``; then 1.5 s more are read to
    count further ``ready`` lines.
    """
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, '-m', *args], cwd=src, env=_env(src),
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    os.set_blocking(p.stdout.fileno(), False)
    first = ready = guard = ready_cpu = None
    wants_guard = args[0].endswith('policy_node')
    warns, lines = [], []
    end = t0 + timeout
    try:
        while time.perf_counter() < end:
            line = p.stdout.readline()
            if not line:
                if p.poll() is not None:
                    break
                time.sleep(0.01)
                continue
            now = time.perf_counter() - t0
            lines.append(line.rstrip())
            if first is None:
                first = now
                end = min(end, t0 + now + 10.0)
            if '[WARN]' in line or '[ERROR]' in line:
                warns.append(line.strip()[:200])
            if 'command guard loaded' in line:
                guard = now
                end = min(end, time.perf_counter() + 1.5)
            if line.rstrip().endswith('ready') and ready is None:
                ready = now
                ready_cpu = _proc_cpu(p.pid)
                end = time.perf_counter() + (30.0 if wants_guard and guard is None else 1.5)
    finally:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
    return {'first_line_s': first, 'ready_s': ready, 'ready_cpu_s': ready_cpu,
            'guard_loaded_s': guard, 'warnings': warns,
            'ready_lines': sum(1 for x in lines if x.endswith('ready'))}


def _median(xs: Iterable[float | None]) -> float | None:
    xs = [x for x in xs if x is not None]
    return round(statistics.median(xs), 3) if xs else None


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--repeat', type=int, default=3)
    ap.add_argument('--src', default=str(ROOT))
    ap.add_argument('--out', default=None)
    ap.add_argument('--only', default='', help='comma-separated names to run (default: all)')
    a = ap.parse_args(argv)
    src = Path(a.src).resolve()
    res: dict = {'loadavg_before': Path('/proc/loadavg').read_text().split()[:3],
                 'command': ' '.join(['python', 'benchmarks/bench_startup.py', *(argv or
                                                                              sys.argv[1:])]),
                 'src': str(src), 'cli_s': {}, 'cli_cpu_s': {}, 'nodes': {},
                 'note': 'wall times depend on the load; cpu_s (user + system of the process) '
                         'much less: on an idle core wall ~ CPU + I/O waits'}
    only = {s.strip() for s in a.only.split(',') if s.strip()}
    for name, args in CLIS.items():
        if only and name not in only:
            continue
        runs = [time_cli(args, src) for _ in range(a.repeat)]
        res['cli_s'][name] = _median(w for w, _ in runs)
        res['cli_cpu_s'][name] = _median(c for _, c in runs)
        print(name, res['cli_s'][name], 's wall', res['cli_cpu_s'][name], 's CPU', flush=True)
    for name, args in NODES.items():
        if only and name not in only:
            continue
        runs = [time_node(args, src) for _ in range(a.repeat)]
        res['nodes'][name] = {'first_line_s': _median(r['first_line_s'] for r in runs),
                              'ready_s': _median(r['ready_s'] for r in runs),
                              'ready_cpu_s': _median(r['ready_cpu_s'] for r in runs),
                              'guard_loaded_s': _median(r['guard_loaded_s'] for r in runs),
                              'ready_lines': max(r['ready_lines'] for r in runs),
                              'warnings': sorted({w.split(']: ', 1)[-1][:120]
                                                  for r in runs for w in r['warnings']})}
        print(name, res['nodes'][name], flush=True)
    res['loadavg_after'] = Path('/proc/loadavg').read_text().split()[:3]
    if a.out:
        Path(a.out).write_text(json.dumps(res, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
