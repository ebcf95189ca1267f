"""``origami-sweep CONFIG.yaml``: multi-seed training grids on Ray, aggregated into a table.

    origami-sweep config/sweep.yaml                  # local Ray, `workers` trials at a time
    origami-sweep config/sweep.yaml --address auto   # an existing Ray cluster
    origami-sweep config/sweep.yaml --report-only    # aggregate what is there, train nothing
    origami-sweep config/sweep.yaml --tasks two_obstacles --seeds 0 1   # run a subset now

The grid is tasks x methods x seeds x hyper-parameters (``grid``: dotted ``config/training.yaml``
keys with lists of values, passed as ``origami-train --set``). One trial is one ``origami-train``
process (one Ray task, ``num_cpus=1``), writing its checkpoint to
``<out>/<task>/<method>[__<hyper-parameters>]/seed<k>/`` in the usual checkpoint layout.

- Resumes: a trial whose checkpoint already holds its full budget is skipped; any other is
  started with ``--resume`` (an interrupted trial continues from its last periodic checkpoint).
- A failing trial is recorded (exit status, log file) and does not stop the others.
- ``<out>/sweep_state.json`` keeps every trial's status and wall time (summed over resumes).
- The aggregate (``results`` folder, default ``docs``): ``results.md`` / ``results.json`` per task
  and method: successes out of seeds (deterministic policy, exact final design; and on the
  randomised arms of the run's evaluation), median and spread of the final distance, steps to
  the first successful evaluation, wall time; ``img/sweep_<task>.png``: evaluation curves with a
  band over seeds.

Config keys: ``out`` (trial root), ``results`` (aggregate folder), ``workers`` (concurrent trials
on local Ray), ``tasks`` ({task: {timesteps: N}}), ``methods`` ({method: {seeds: [...],
timesteps: N (optional, overrides the task's), tasks: [...] (optional, a subset of the
tasks), design: NAME (optional, the ``--design`` it trains; default the method's own name),
set: {dotted.key: value} (optional, ``--set`` for every trial of the method)}}): a named variant
such as ``coopt_lr1e-2: {design: coopt, set: {coopt.lr: 0.01}, seeds: [0, 1, 2]}`` is its own
row of the table and its own trial folder. ``grid`` (optional), ``train_args`` (extra
``origami-train`` arguments, a list), ``env`` (extra environment variables for the trials).
"""
from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml
from tqdm import tqdm

from origami_ros.coopt.checkpoint import is_complete
from origami_ros.files import save_figure, write_json, write_text

THREAD_ENV = {'NUMBA_NUM_THREADS': '1', 'OMP_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1'}


@dataclass
class Trial:
    """One training run of the grid."""

    task: str
    method: str
    seed: int
    timesteps: int
    overrides: dict = field(default_factory=dict)
    design: str = ''                 # ``--design`` (empty: the method's name)
    fixed: dict = field(default_factory=dict)   # the method's own ``set`` (not in the label)

    @property
    def group(self) -> str:
        """Method plus hyper-parameters (the table's row label)."""
        if not self.overrides:
            return self.method
        return self.method + '__' + ','.join(f'{k}={v}' for k, v in sorted(self.overrides.items()))

    @property
    def key(self) -> str:
        """``task/group/seed<k>``: the trial's name in the sweep state."""
        return f'{self.task}/{self.group}/seed{self.seed}'


def load_sweep(path: Path) -> dict:
    """Read and check a sweep configuration.

    Raises:
        SystemExit: a missing or malformed entry, named.
    """
    try:
        cfg = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise SystemExit(f'origami-sweep: cannot read {path}: {e}') from None
    if not isinstance(cfg, dict):
        raise SystemExit(f'origami-sweep: {path} must be a mapping')
    for k in ('tasks', 'methods'):
        if not isinstance(cfg.get(k), dict) or not cfg[k]:
            raise SystemExit(f'origami-sweep: {path}: `{k}` must be a non-empty mapping')
    for t, tc in cfg['tasks'].items():
        if not isinstance(tc, dict) or int(tc.get('timesteps', 0)) <= 0:
            raise SystemExit(f'origami-sweep: {path}: tasks.{t}.timesteps must be a positive '
                             'integer')
    for m, mc in cfg['methods'].items():
        if not isinstance(mc, dict) or not mc.get('seeds'):
            raise SystemExit(f'origami-sweep: {path}: methods.{m}.seeds must be a non-empty list')
        if not isinstance(mc.get('design', m), str) or not isinstance(mc.get('set', {}), dict):
            raise SystemExit(f'origami-sweep: {path}: methods.{m}.design must be a name and '
                             f'methods.{m}.set a mapping of dotted keys to values')
        unknown = set(mc.get('tasks') or []) - set(cfg['tasks'])
        if 'tasks' in mc and (not isinstance(mc['tasks'], list) or not mc['tasks'] or unknown):
            raise SystemExit(f'origami-sweep: {path}: methods.{m}.tasks must be a non-empty '
                             f'list of the sweep\'s tasks {sorted(cfg["tasks"])}')
    grid = cfg.get('grid') or {}
    if not isinstance(grid, dict) or any(not isinstance(v, list) or not v
                                         for v in grid.values()):
        raise SystemExit(f'origami-sweep: {path}: `grid` maps dotted keys to non-empty lists')
    cfg.setdefault('out', 'runs/sweep')
    cfg.setdefault('results', 'docs')
    cfg.setdefault('workers', 1)
    cfg.setdefault('train_args', [])
    cfg.setdefault('env', {})
    return cfg


def expand(cfg: dict) -> list[Trial]:
    """All trials of the grid, in the order they are queued.

    Methods as listed, then hyper-parameters, seed, task: with few workers every method gets its
    first seeds early.
    """
    grid = cfg.get('grid') or {}
    keys = sorted(grid)
    combos = [dict(zip(keys, vals))
              for vals in itertools.product(*(grid[k] for k in keys))] or [{}]
    trials = []
    for method, mc in cfg['methods'].items():
        for ov in combos:
            for seed in mc['seeds']:
                for task, tc in cfg['tasks'].items():
                    if task not in mc.get('tasks', cfg['tasks']):
                        continue
                    steps = int(mc.get('timesteps', tc['timesteps']))
                    trials.append(Trial(task, method, int(seed), steps, dict(ov),
                                        design=mc.get('design', ''),
                                        fixed=dict(mc.get('set') or {})))
    return trials


def trial_dir(out: Path, t: Trial) -> Path:
    """Checkpoint directory of a trial: ``<out>/<task>/<group>/seed<k>``."""
    return out / t.task / t.group / f'seed{t.seed}'


def finished(path: Path, timesteps: int) -> bool:
    """Whether ``path`` holds a complete checkpoint of the full budget."""
    if not is_complete(path):
        return False
    manifest = json.loads((path / 'manifest.json').read_text())
    return int(manifest.get('timesteps', -1)) >= timesteps


def train_command(t: Trial, path: Path, extra: list) -> list[str]:
    """The ``origami-train`` command line of a trial (``--resume``: continue if interrupted)."""
    cmd = [sys.executable, '-m', 'origami_ros.cli.train', '--task', t.task,
           '--design', t.design or t.method, '--timesteps', str(t.timesteps),
           '--seed', str(t.seed),
           '--out', str(path), '--resume', '--no-progress', *map(str, extra)]
    for k, v in sorted({**t.fixed, **t.overrides}.items()):
        cmd += ['--set', f'{k}={v}']
    return cmd


def ray_node_id() -> str | None:
    """The id of the Ray node this runs on (None outside a Ray worker)."""
    try:
        import ray  # noqa: PLC0415 - lazy: only inside a Ray worker
        return ray.get_runtime_context().get_node_id()
    except Exception:               # not on Ray (a plain call): no node
        return None


def run_trial(cmd: list[str], log_path: str, env: dict) -> dict:
    """Run one trial's training process; never raises (the result says what happened).

    The result has the exit status ``rc``, ``wall_s`` and the Ray node that ran it
    (``node_id``, ``host``: on a cluster, where each trial ran).
    """
    t0 = time.time()
    where = {'node_id': ray_node_id(), 'host': socket.gethostname()}
    full_env = {**os.environ, **THREAD_ENV, **{k: str(v) for k, v in env.items()}}
    try:
        Path(log_path).parent.mkdir(parents=True, exist_ok=True)
        with open(log_path, 'a') as log:
            log.write(f'\n$ {" ".join(cmd)}\n')
            log.flush()
            rc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT,
                                env=full_env).returncode
    except Exception as e:          # a trial's failure must not stop the sweep
        return {'rc': -1, 'error': repr(e), 'wall_s': time.time() - t0, **where}
    return {'rc': int(rc), 'wall_s': time.time() - t0, **where}


def run_sweep(cfg: dict, address: str | None, workers: int | None) -> dict:
    """Run every unfinished trial on Ray; returns the state (per trial: status, wall time)."""
    import ray  # noqa: PLC0415 - lazy: heavy, and only needed when trials are run

    out = Path(cfg['out'])
    out.mkdir(parents=True, exist_ok=True)
    state_path = out / 'sweep_state.json'
    state = json.loads(state_path.read_text()) if state_path.is_file() else {}
    trials = expand(cfg)
    todo = []
    for t in trials:
        st = state.setdefault(t.key, {'wall_s': 0.0, 'runs': 0})
        st.update(trial=asdict(t))
        if finished(trial_dir(out, t), t.timesteps):
            st['status'] = 'done'
        else:
            todo.append(t)
    write_json(state_path, state)
    print(f'origami-sweep: {len(trials)} trials, {len(trials) - len(todo)} already done, '
          f'{len(todo)} to run', flush=True)
    if not todo:
        return state
    n = int(workers or cfg['workers'])
    address = address or os.environ.get('RAY_ADDRESS')
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(num_cpus=n, include_dashboard=False, log_to_driver=False)
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_trial)
        refs = {}
        for t in todo:
            path = trial_dir(out, t)
            log_path = str(path.with_name(path.name + '.log'))
            cmd = train_command(t, path, cfg['train_args'])
            refs[remote.remote(cmd, log_path, cfg['env'])] = (t, log_path)
            state[t.key].update(status='queued', log=log_path)
        write_json(state_path, state)
        bar = tqdm(total=len(refs), desc='trials')
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for r in ready:
                t, log_path = refs[r]
                try:
                    res = ray.get(r)
                except Exception as e:   # a lost worker: record it and carry on
                    res = {'rc': -1, 'error': repr(e), 'wall_s': 0.0}
                st = state[t.key]
                st['wall_s'] = float(st.get('wall_s', 0.0)) + float(res['wall_s'])
                st['runs'] = int(st.get('runs', 0)) + 1
                ok = res['rc'] == 0 and finished(trial_dir(out, t), t.timesteps)
                st['status'] = 'done' if ok else 'failed'
                st['rc'] = res['rc']
                if 'error' in res:
                    st['error'] = res['error']
                if res.get('node_id'):
                    st.setdefault('nodes', []).append(res['node_id'])
                if not ok:
                    print(f'origami-sweep: trial {t.key} failed (exit {res["rc"]}); '
                          f'log {log_path}', flush=True)
                write_json(state_path, state)
                bar.update(1)
        bar.close()
    finally:
        ray.shutdown()
    return state


# ---------------------------------------------------------------------------- aggregation
def _evals(path: Path) -> list[dict]:
    f = path / 'evals.csv'
    if not f.is_file():
        return []
    with open(f) as fh:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def aggregate(cfg: dict, state: dict) -> list[dict]:
    """Per task and method group: successes, distances, steps to first success, wall time.

    Every number comes from the trials' ``evals.csv`` (the deterministic policy on the exact
    final design at the end of the run, and on the run's randomised evaluation arms).
    """
    out = Path(cfg['out'])
    groups: dict = {}
    for t in expand(cfg):
        path = trial_dir(out, t)
        if not finished(path, t.timesteps):
            continue
        ev = _evals(path)
        if not ev:
            continue
        last = ev[-1]
        first = next((int(r['timesteps']) for r in ev if r['success'] >= 1.0), None)
        g = groups.setdefault((t.task, t.group), {'task': t.task, 'method': t.group,
                                                  'timesteps': t.timesteps, 'seeds': [],
                                                  'curves': []})
        g['seeds'].append({'seed': t.seed, 'success': bool(last['success'] >= 1.0),
                           'final_distance_mm': last['final_distance_mm'],
                           'collided': bool(last['collided']),
                           'dr_success': last.get('dr_success'),
                           'dr_collision': last.get('dr_collision'),
                           'first_success_steps': first,
                           'wall_s': state.get(t.key, {}).get('wall_s'), 'checkpoint': str(path)})
        g['curves'].append([(r['timesteps'], r['final_distance_mm'], r['success'])
                            for r in ev])
    rows = []
    for g in groups.values():
        s = g['seeds']
        d = np.array([x['final_distance_mm'] for x in s])
        fs = [x['first_success_steps'] for x in s]
        wall = [x['wall_s'] for x in s if x['wall_s']]
        dr = [x['dr_success'] for x in s if x['dr_success'] is not None]
        first = [f if f is not None else np.inf for f in fs]
        rows.append({
            'task': g['task'], 'method': g['method'], 'timesteps': g['timesteps'],
            'n_seeds': len(s), 'successes': int(sum(x['success'] for x in s)),
            'final_distance_median_mm': float(np.median(d)),
            'final_distance_min_mm': float(d.min()), 'final_distance_max_mm': float(d.max()),
            # seeds that never succeed count as "later than the budget" (inf)
            'first_success_median_steps': (float(np.median(first))
                                           if any(f is not None for f in fs) else None),
            'dr_success_mean': float(np.mean(dr)) if dr else None,
            'wall_s_median': float(np.median(wall)) if wall else None,
            'per_seed': s, 'curves': g['curves']})
    return rows


def _fmt_steps(x: float | None) -> str:
    if x is None:
        return 'never'
    if not np.isfinite(x):
        return '> budget'
    return f'{x / 1e6:.2f} M'


def write_report(rows: list[dict], results: Path) -> None:
    """``results.md``, ``results.json`` and ``img/sweep_<task>.png`` (bands over seeds).

    Args:
        rows: the output of :func:`aggregate`.
        results: output folder.
    """
    import matplotlib  # noqa: PLC0415 - lazy: plotting only when reporting
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415 - after the backend is chosen

    results.mkdir(parents=True, exist_ok=True)
    (results / 'img').mkdir(exist_ok=True)
    lines = ['<!-- generated by origami-sweep; do not edit -->',
             ('| task | method | budget | successes / seeds | final distance median [min, max] '
              '(mm) | steps to first success (median) | success on randomised arms (mean) | '
              'wall time per trial (median) |'),
             '|---|---|---|---|---|---|---|---|']
    for r in sorted(rows, key=lambda r: (r['task'], r['method'])):
        dr = 'n/a' if r['dr_success_mean'] is None else f"{100 * r['dr_success_mean']:.0f} %"
        wall = 'n/a' if r['wall_s_median'] is None else f"{r['wall_s_median'] / 60:.1f} min"
        lines.append(f"| {r['task']} | {r['method']} | {r['timesteps'] / 1e6:g} M | "
                     f"{r['successes']} / {r['n_seeds']} | {r['final_distance_median_mm']:.2f} "
                     f"[{r['final_distance_min_mm']:.2f}, {r['final_distance_max_mm']:.2f}] | "
                     f"{_fmt_steps(r['first_success_median_steps'])} | {dr} | {wall} |")
    lines += ['', 'Per seed (final distance mm / first success):', '']
    for r in sorted(rows, key=lambda r: (r['task'], r['method'])):
        per = ', '.join(f"s{x['seed']}: {x['final_distance_mm']:.2f}"
                        f"{' ✓' if x['success'] else ''} / {_fmt_steps(x['first_success_steps'])}"
                        for x in sorted(r['per_seed'], key=lambda x: x['seed']))
        lines.append(f"- {r['task']} {r['method']}: {per}")
    write_text(results / 'results.md', '\n'.join(lines) + '\n')
    table = [{k: v for k, v in r.items() if k != 'curves'} for r in rows]
    write_json(results / 'results.json', table)
    for task in sorted({r['task'] for r in rows}):
        fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 3.6))
        for r in [r for r in rows if r['task'] == task]:
            grid_t = sorted({c[0] for cur in r['curves'] for c in cur})
            dist = np.array([[{c[0]: c[1] for c in cur}.get(t, np.nan) for t in grid_t]
                             for cur in r['curves']])
            succ = np.array([[{c[0]: c[2] for c in cur}.get(t, np.nan) for t in grid_t]
                             for cur in r['curves']])
            med = np.nanmedian(dist, axis=0)
            line, = ax.plot(grid_t, med, lw=1.3, label=f"{r['method']} ({r['n_seeds']} seeds)")
            ax.fill_between(grid_t, np.nanmin(dist, axis=0), np.nanmax(dist, axis=0),
                            color=line.get_color(), alpha=0.2)
            ax2.plot(grid_t, np.nanmean(succ, axis=0), lw=1.3, color=line.get_color(),
                     label=r['method'])
        ax.set_yscale('log')
        ax.axhline(3.0, color='k', lw=0.8, ls='--')
        ax.set_ylabel('final distance (mm), median, band min-max')
        ax2.set_ylabel('fraction of seeds succeeding')
        for a in (ax, ax2):
            a.set_xlabel('environment steps')
            a.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.suptitle(f'{task}: deterministic evaluation during training (exact final design)')
        fig.tight_layout()
        save_figure(fig, results / 'img' / f'sweep_{task}.png', dpi=110)
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``origami-sweep``; exit status 1 if any selected trial failed."""
    ap = argparse.ArgumentParser(prog='origami-sweep', description=__doc__.split('\n')[0])
    ap.add_argument('config', help='sweep configuration (YAML)')
    ap.add_argument('--address', '--ray-address', dest='address', default=None,
                    help='Ray cluster address, e.g. 127.0.0.1:6379 or auto (default: '
                         '$RAY_ADDRESS, else start Ray locally)')
    ap.add_argument('--workers', type=int, default=None,
                    help='concurrent trials on local Ray (config `workers`)')
    ap.add_argument('--report-only', action='store_true',
                    help='aggregate existing trials, train nothing')
    ap.add_argument('--tasks', nargs='+', default=None, help='run only these tasks of the grid')
    ap.add_argument('--methods', nargs='+', default=None,
                    help='run only these methods of the grid')
    ap.add_argument('--seeds', nargs='+', type=int, default=None,
                    help='run only these seeds of the grid')
    ap.add_argument('--dry-run', action='store_true',
                    help='print the trials and their commands, run nothing')
    args = ap.parse_args(argv)
    cfg = load_sweep(Path(args.config))
    full = cfg
    if args.tasks or args.methods or args.seeds:
        # a subset to run now (the report still covers every finished trial of the whole grid)
        tasks = {k: v for k, v in cfg['tasks'].items() if not args.tasks or k in args.tasks}
        methods = {k: dict(v, seeds=[s for s in v['seeds'] if not args.seeds or s in args.seeds])
                   for k, v in cfg['methods'].items() if not args.methods or k in args.methods}
        cfg = dict(cfg, tasks=tasks, methods=methods)
        cfg['methods'] = {k: v for k, v in cfg['methods'].items() if v['seeds']}
        if not cfg['tasks'] or not cfg['methods']:
            raise SystemExit('origami-sweep: --tasks/--methods/--seeds select no trial')
    out = Path(cfg['out'])
    if args.dry_run:
        for t in expand(cfg):
            done = 'done' if finished(trial_dir(out, t), t.timesteps) else 'todo'
            print(done, ' '.join(train_command(t, trial_dir(out, t), cfg['train_args'])))
        return 0
    if args.report_only:
        sp = out / 'sweep_state.json'
        state = json.loads(sp.read_text()) if sp.is_file() else {}
    else:
        state = run_sweep(cfg, args.address, args.workers)
    rows = aggregate(full, state)
    write_report(rows, Path(cfg['results']))
    print((Path(cfg['results']) / 'results.md').read_text())
    failed = [t.key for t in expand(cfg) if state.get(t.key, {}).get('status') == 'failed']
    if failed:
        print(f'origami-sweep: {len(failed)} trial(s) failed: {failed}', file=sys.stderr)
    return 1 if failed else 0


if __name__ == '__main__':
    sys.exit(main())
