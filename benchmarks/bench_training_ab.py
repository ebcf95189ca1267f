#!/usr/bin/env python3
"""Training throughput, this checkout against a git commit: ``bench_training.py`` interleaved.

    NUMBA_NUM_THREADS=1 nice -n 10 python benchmarks/bench_training_ab.py --old-ref 497ebb1 \
        [--rounds 3] [--steps 65536] [--out-dir out/bench_training_ab]

``--old-ref REF`` extracts ``origami_ros/`` and ``config/`` of commit ``REF`` (``git archive``)
into ``--cache-dir``/<full sha> (default ``/tmp/origami_ros_ab_training``; reused when there).
When ``REF``'s ``origami_ros/model/`` is this checkout's (``git diff --quiet REF --
origami_ros/model``), the extracted tree's ``model/`` is a link to this checkout's, so numba's
cache of the model kernels (minutes to compile) serves both. Each round runs this checkout's
``benchmarks/bench_training.py`` once per tree in a fresh process (``PYTHONPATH`` = the tree),
old then new in odd rounds and new then old in even ones (ABBA: a drift of the machine's load
hits both alike), after one short untimed run per tree (numba's caches, the OS's file cache).
Every run's JSON is written as ``old_<round>.json`` / ``new_<round>.json`` in ``--out-dir``;
the summary (each ratio's per-run values and median per tree, the update-normalised ratios
of ``bench_training.update_normalised`` among them, each phase's CPU, load averages) goes to
``summary.json`` there and is printed (``--summarise-only``: again from the runs' files).
"""
from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import subprocess
import sys
import tarfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KEYS = ('ratio_to_null_ppo_cpu', 'ratio_run_cpu', 'ratio_loop_cpu', 'ratio_to_null_ppo',
        'ratio_run', 'ratio_loop', 'ratio_to_null_ppo_cpu_update_normalised',
        'ratio_loop_cpu_update_normalised')


def old_tree(ref: str, cache: Path) -> Path:
    """``origami_ros/`` and ``config/`` of commit ``ref`` under ``cache``/<sha> (made once)."""
    sha = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', ref], check=True,
                         capture_output=True, text=True).stdout.strip()
    dest = cache / sha
    if (dest / 'origami_ros').is_dir():
        return dest
    tar = subprocess.run(['git', '-C', str(ROOT), 'archive', '--format=tar', sha, 'origami_ros',
                          'config'], check=True, capture_output=True).stdout
    tmp = cache / (sha + '.tmp')
    tmp.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(tar)) as t:
        t.extractall(tmp, filter='data')
    same_model = subprocess.run(['git', '-C', str(ROOT), 'diff', '--quiet', sha, '--',
                                 'origami_ros/model']).returncode == 0
    if same_model:      # the same kernels: share this checkout's numba cache
        model = tmp / 'origami_ros' / 'model'
        subprocess.run(['rm', '-rf', str(model)], check=True)
        model.symlink_to(ROOT / 'origami_ros' / 'model')
    tmp.rename(dest)
    return dest


def run(tree: Path, steps: int, out: Path | None) -> dict | None:
    """One ``bench_training.py`` run with ``tree``'s ``origami_ros``; its JSON (None: untimed)."""
    env = dict(os.environ, PYTHONPATH=str(tree), ORIGAMI_ROS_CONFIG_DIR=str(tree / 'config'))
    cmd = [sys.executable, str(ROOT / 'benchmarks' / 'bench_training.py'), '--steps', str(steps),
           '--out', str(out if out is not None else Path('/dev/null'))]
    if out is None:
        cmd.append('--no-null')
    subprocess.run(cmd, check=True, env=env, cwd='/', stdout=subprocess.DEVNULL)
    return json.loads(out.read_text()) if out is not None else None


def main(argv: list[str] | None = None) -> int:
    """Run the interleaved A/B (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--old-ref', required=True)
    ap.add_argument('--rounds', type=int, default=3)
    ap.add_argument('--steps', type=int, default=65536)
    ap.add_argument('--out-dir', default='out/bench_training_ab')
    ap.add_argument('--cache-dir', default='/tmp/origami_ros_ab_training')
    ap.add_argument('--summarise-only', action='store_true',
                    help="re-read --out-dir's old_<r>.json / new_<r>.json and rewrite "
                         'summary.json (figures added since are computed from their phases)')
    args = ap.parse_args(argv)
    out = Path(args.out_dir).resolve()      # the runs start in /
    out.mkdir(parents=True, exist_ok=True)
    res: dict[str, list[dict]] = {'old': [], 'new': []}
    if args.summarise_only:
        sys.path.insert(0, str(ROOT / 'benchmarks'))
        from bench_training import update_normalised  # noqa: PLC0415 - imports torch, SB3
        prev = json.loads((out / 'summary.json').read_text())
        for name in res:
            for r in range(1, args.rounds + 1):
                j = json.loads((out / f'{name}_{r}.json').read_text())
                j.update(update_normalised(j))
                res[name].append(j)
        head = prev['new_ref']
    else:
        trees = {'old': old_tree(args.old_ref, Path(args.cache_dir)), 'new': ROOT}
        for tree in trees.values():
            run(tree, 2048, None)
        for r in range(1, args.rounds + 1):
            for name in (('old', 'new') if r % 2 else ('new', 'old')):
                res[name].append(run(trees[name], args.steps, out / f'{name}_{r}.json'))
                j = res[name][-1]
                print(f'round {r} {name}: ' + ', '.join(f'{k} {j[k]:.3f}' for k in KEYS[:3])
                      + f"; load {j['load_avg_before'][0]:.2f} -> {j['load_avg'][0]:.2f}",
                      flush=True)
        head = subprocess.run(['git', '-C', str(ROOT), 'describe', '--always', '--dirty'],
                              capture_output=True, text=True).stdout.strip()
    summary = {'old_ref': args.old_ref, 'new_ref': head, 'steps': args.steps,
               'rounds': args.rounds,
               'order': 'ABBA (old first in odd rounds)'}
    for name, runs in res.items():
        summary[name] = {k: {'runs': [round(j[k], 4) for j in runs],
                             'median': round(statistics.median(j[k] for j in runs), 4)}
                         for k in KEYS}
        for side in ('training', 'null'):
            for ph in ('rollout', 'update'):
                summary[name][f'{side}_{ph}_cpu_s'] = [
                    round(j['phases'][side][f'{ph}_cpu_s'], 3) for j in runs]
        summary[name]['training_other_cpu_s'] = [
            round(j['cpu_s'] - j['phases']['training']['rollout_cpu_s']
                  - j['phases']['training']['update_cpu_s'], 3) for j in runs]
        summary[name]['load_avg'] = [[round(j['load_avg_before'][0], 2),
                                      round(j['load_avg'][0], 2)] for j in runs]
    (out / 'summary.json').write_text(json.dumps(summary, indent=1) + '\n')
    for k in KEYS:
        old, new = summary['old'][k]['median'], summary['new'][k]['median']
        print(f'{k:40s} old {old:.3f}  new {new:.3f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
