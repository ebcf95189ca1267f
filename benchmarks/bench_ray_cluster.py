"""``origami-sweep`` on a two-node Ray cluster on this machine: where the trials ran, their cost.

Starts a Ray head (``--num-cpus 1``) and a second node joining it (``--num-cpus 1``), both on
this machine with their own temporary folder and port, runs a test-sized sweep (``--trials``
trials of ``S4`` on ``one_obstacle``, ``--steps`` steps each, evaluation off) with
``origami-sweep --ray-address``, records the Ray node of every trial (``sweep_state.json``
``nodes``) against the cluster's node list, and stops the two nodes it started (by process id,
so that no other Ray on the machine is touched; on a machine of your own ``ray stop`` does the
same). A trial's wall time covers process start-up, training and the final checkpoint.

    python benchmarks/bench_ray_cluster.py --steps 512 --out docs/bench_ray_cluster.json

``--config`` runs a real sweep on the cluster instead (its trials and report under ``--runs``),
e.g. issue 25's 5-seed x 2-task ``coopt_mb`` sweep at the paper's budgets:

    python benchmarks/bench_ray_cluster.py --config config/sweep.yaml --methods coopt_mb \
        --runs out/sweep_cluster --out docs/perf/sweep_cluster.json
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

RAY = str(Path(sys.executable).with_name('ray'))
# Ray 2.60's head enables token authentication (the token in ~/.ray/auth_token); a joining node
# and a driver use it only with RAY_AUTH_MODE=token, else they are refused ("InvalidAuthToken")
RAY_ENV = {**os.environ, 'RAY_AUTH_MODE': 'token'}


def start_cluster(port: int, tmp: Path) -> list[str]:
    """Start the head and a second node; returns the commands run."""
    common = ['--num-cpus', '1', '--disable-usage-stats', '--object-store-memory', '100000000',
              '--node-ip-address', '127.0.0.1']
    head = [RAY, 'start', '--head', '--port', str(port), '--include-dashboard=false',
            '--temp-dir', str(tmp), *common]
    worker = [RAY, 'start', '--address', f'127.0.0.1:{port}', *common]
    for cmd in (head, worker):
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=RAY_ENV)
        if r.returncode != 0:
            raise RuntimeError(f'{" ".join(cmd)} failed:\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}')
    return [' '.join(c[1:]) for c in (head, worker)]


def start_with_retries(port: int, tmp: Path, tries: int) -> tuple[list[str], list[str]]:
    """:func:`start_cluster`, retried (Ray gives a node 30 s to register; load can miss it).

    Returns:
        The commands, and the errors of the failed tries.
    """
    errors = []
    for _ in range(tries):
        try:
            return start_cluster(port, tmp), errors
        except RuntimeError as e:
            errors.append([x for x in str(e).splitlines() if x.strip()][-1][:300])
            stop_cluster(tmp, port)
            time.sleep(10.0)
    raise RuntimeError(f'the cluster did not start in {tries} tries: {errors}')


def cluster_nodes(address: str) -> list[dict]:
    """The cluster's alive nodes (id, CPUs), read by a short Ray client."""
    code = ('import json, sys, ray; ray.init(address=sys.argv[1], log_to_driver=False); '
            'print(json.dumps([{"node_id": n["NodeID"], "cpus": n["Resources"].get("CPU", 0)}'
            ' for n in ray.nodes() if n["Alive"]])); ray.shutdown()')
    r = subprocess.run([sys.executable, '-c', code, address], capture_output=True, text=True,
                       timeout=120, check=True, env=RAY_ENV)
    return json.loads(r.stdout.strip().splitlines()[-1])


def own_ray_pids(tmp: Path, port: int) -> list[int]:
    """Process ids of this cluster's Ray processes (command lines naming ``tmp`` or the port)."""
    out = []
    for d in Path('/proc').iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
        except OSError:
            continue
        ours = str(tmp) in cmd or (f'127.0.0.1:{port}' in cmd and 'ray' in cmd)
        if ours and int(d.name) != os.getpid():
            out.append(int(d.name))
    return out


def stop_cluster(tmp: Path, port: int) -> int:
    """Stop this cluster's processes by id (TERM, then KILL what is left); how many there were."""
    pids = own_ray_pids(tmp, port)
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in pids:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        time.sleep(3.0)
        pids = [p for p in pids if Path(f'/proc/{p}').exists()]
    return len(own_ray_pids(tmp, port))


def main() -> int:
    """Start the cluster, run the sweep on it, write the report, stop the cluster."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--steps', type=int, default=512)
    ap.add_argument('--trials', type=int, default=2)
    ap.add_argument('--port', type=int, default=6393)
    ap.add_argument('--out', default='out/bench_ray_cluster.json')
    ap.add_argument('--config', default=None,
                    help='run this sweep configuration on the cluster instead of the '
                         'test-sized one (e.g. config/sweep.yaml; its out and results are '
                         'moved under --runs)')
    ap.add_argument('--methods', nargs='+', default=None,
                    help="with --config: only these methods (origami-sweep's --methods)")
    ap.add_argument('--runs', default=None,
                    help='with --config: folder for its trials and report (default: temporary)')
    a = ap.parse_args()
    from origami_ros.cli.sweep import main as sweep_main  # noqa: PLC0415 - after parsing

    tmp = Path(tempfile.mkdtemp(prefix='origami_ray_'))
    address = f'127.0.0.1:{a.port}'
    report = {'command': 'python benchmarks/bench_ray_cluster.py ' + ' '.join(sys.argv[1:]),
              'load_avg_start': os.getloadavg(), 'machine_cores': os.cpu_count()}
    try:
        report['ray_start'], report['failed_starts'] = start_with_retries(a.port, tmp, 4)
        report['cluster_nodes'] = cluster_nodes(address)
        runs = Path(a.runs) if a.runs else tmp
        if a.config:                    # a real sweep (its trials as configured)
            cfg = yaml.safe_load(Path(a.config).read_text())
            cfg.update(out=str(runs / 'runs'), results=str(runs / 'results'))
        else:                           # the test-sized one
            cfg = {'workers': 1, 'out': str(runs / 'runs'), 'results': str(runs / 'results'),
                   'tasks': {'one_obstacle': {'timesteps': a.steps}},
                   'methods': {'S4': {'seeds': list(range(a.trials))}},
                   'train_args': ['--set', 'evaluation.every=0', '--set',
                                  'evaluation.snapshot_every=0', '--checkpoint-every',
                                  str(10 * a.steps)]}
        path = tmp / 'sweep.yaml'
        path.write_text(yaml.safe_dump(cfg))
        select = ['--methods', *a.methods] if a.config and a.methods else []
        report['sweep_command'] = ' '.join(['origami-sweep', a.config or path.name, *select,
                                            '--ray-address', address])
        os.environ['RAY_AUTH_MODE'] = 'token'      # the sweep's driver joins the cluster
        t0 = time.perf_counter()
        rc = sweep_main([str(path), *select, '--ray-address', address])
        report['sweep_wall_s'] = round(time.perf_counter() - t0, 2)
        state = json.loads((runs / 'runs' / 'sweep_state.json').read_text())
        report['exit_status'] = rc
        report['trials'] = {k: {'status': v.get('status'), 'wall_s': round(v['wall_s'], 2),
                                'nodes': v.get('nodes')} for k, v in state.items()}
        used = {n for v in state.values() for n in (v.get('nodes') or [])}
        known = {n['node_id'] for n in report['cluster_nodes']}
        report['distinct_nodes_used'] = len(used)
        report['all_trial_nodes_in_cluster'] = used <= known
    except RuntimeError as e:           # the cluster did not start: say so in the report
        report['error'] = str(e)[:2000]
    finally:
        report['ray_processes_left_after_stop'] = stop_cluster(tmp, a.port)
        report['load_avg_end'] = os.getloadavg()
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + '\n')
    print(json.dumps(report, indent=2))
    return 0 if report.get('exit_status') == 0 and report.get('distinct_nodes_used') == 2 else 1


if __name__ == '__main__':
    raise SystemExit(main())
