#!/usr/bin/env python3
"""A/B speed of the forward model: this checkout against a git commit, in one process.

    NUMBA_NUM_THREADS=1 PYTHONPATH=. python benchmarks/bench_model_ab.py --old-ref fb1be87 \
        [--reps 40] [--out out/bench_model_ab.json]

``--old-ref REF`` extracts ``origami_ros/`` and ``config/`` of commit ``REF`` of this
repository (``git archive REF origami_ros config``) into ``--cache-dir``/<full sha> (default
``/tmp/origami_ros_ab``; reused when it is already there, so numba's cache of the old
kernels is reused as well) and benchmarks this checkout against it. ``fb1be87`` is the
commit just before the kernels were split (``git log --oneline -1 e04df92^``).
``--old PATH`` takes an existing tree instead (one holding ``origami_ros/``). An A/A run
(``--old-ref HEAD`` on an unchanged checkout) shows the noise of the machine.

The other tree's ``origami_ros`` is imported under another package name beside this one and
both ``ForwardModel``s are timed on the same inputs (5 modules, batch B, random designs):
a warm walk (every tendon moves <= 5 mm per step from the previous equilibrium) and cold
solves from the straight arm. The two versions alternate rep by rep in the order
ABBA ABBA ... (old, new, new, old, ...), so a drift of the machine's load hits both alike;
process CPU time and wall time are both recorded. Reported per case: the ratio of the
medians (speed new / old, > 1: the new code is faster), and the per-rep ratios' median,
quartiles, range and a bootstrap 95 % interval of their median. The tips of the two versions
are compared (they must agree to 1e-9 mm; the largest difference is reported). The load
average is recorded before and after. Use one numba thread (``NUMBA_NUM_THREADS=1``) and
``nice`` on a shared machine.

Each version runs in its own worker process (this script with ``--worker``; the parent sends
"run", the worker answers with its times and tips as a JSON line), started side by side and
run one at a time, so process CPU time is the solving process's own. In one process the two
versions disturb each other: numba's dispatcher types a call's arguments by a fingerprint that
does not tell two NamedTuple classes of the same field types apart (``State``, ``Arm``,
``Outcome`` of the two trees), so the version typed second misses numba's type cache on every
call and pays a slow Python-level dispatch (~20 ``typeof`` calls per ``solve_batch``; seen
with cProfile, it costs a few per cent of a warm step and moves to whichever version was
called second). ``--in-process`` restores the old one-process method for comparison.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import io
import json
import os
import re
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numba
import numpy as np

import origami_ros
from origami_ros.model import ForwardModel

from _report import cpu_model, write_report

REPO = Path(__file__).resolve().parents[1]
OLD_NAME = 'origami_ros_old'   # the other tree's package is imported under this name
CASES = ('warm_cpu', 'warm_wall', 'cold_cpu', 'cold_wall')


def extract_ref(ref: str, cache_dir: Path, repo: Path = REPO) -> tuple[Path, str]:
    """Export ``origami_ros/`` and ``config/`` of commit ``ref`` into ``cache_dir``/<sha>.

    Args:
        ref: any git revision naming a commit of ``repo``.
        cache_dir: parent folder of the exported trees.
        repo: the git repository.

    Returns:
        ``(root, sha)``: the exported tree (holds ``origami_ros/``) and the full commit hash.

    Raises:
        SystemExit: when ``ref`` is not a commit of ``repo``.
    """
    res = subprocess.run(['git', '-C', str(repo), 'rev-parse', '--verify', '--quiet',
                          f'{ref}^{{commit}}'], capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f'--old-ref {ref!r} is not a commit of {repo}')
    sha = res.stdout.strip()
    root = cache_dir / f'{sha}-{OLD_NAME}'
    if (root / 'origami_ros' / '__init__.py').is_file():
        return root, sha
    cache_dir.mkdir(parents=True, exist_ok=True)
    tar = subprocess.run(['git', '-C', str(repo), 'archive', '--format=tar', sha,
                          'origami_ros', 'config'], capture_output=True, check=True).stdout
    tmp = Path(tempfile.mkdtemp(prefix=f'.{sha[:12]}-', dir=cache_dir))
    with tarfile.open(fileobj=io.BytesIO(tar)) as tf:
        tf.extractall(tmp, filter='data')
    rename_package(tmp / 'origami_ros', OLD_NAME)
    try:
        tmp.rename(root)             # atomic: a half-written export is never used
    except OSError:                  # another run exported it meanwhile
        subprocess.run(['rm', '-rf', str(tmp)], check=True)
    return root, sha


def rename_package(pkg: Path, name: str) -> None:
    """Point the absolute imports of the package ``origami_ros`` at ``pkg`` to ``name``.

    The other tree is imported as ``name`` beside this checkout's ``origami_ros``; an absolute
    ``from origami_ros.x import y`` in it would load this checkout's module (or fail where the
    layout changed), so its import lines are rewritten to ``name``.
    """
    pat = re.compile(r'^(\s*)(from|import) origami_ros(?=[. ])', re.M)
    for p in pkg.rglob('*.py'):
        text = p.read_text()
        new = pat.sub(lambda m: f'{m.group(1)}{m.group(2)} {name}', text)
        if new != text:
            p.write_text(new)


def load_other(root: Path, name: str = OLD_NAME) -> ModuleType:
    """The ``origami_ros.model`` package of the tree at ``root``, imported as ``name``.

    Args:
        root: folder holding the other ``origami_ros/`` package.
        name: package name to import it under (must differ from ``origami_ros``).

    Returns:
        The other tree's ``model`` subpackage.
    """
    pkg = root / 'origami_ros'
    spec = importlib.util.spec_from_file_location(name, pkg / '__init__.py',
                                                  submodule_search_locations=[str(pkg)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return importlib.import_module(f'{name}.model')


def run_case(fm: ForwardModel, S: np.ndarray, walk: np.ndarray,
             Dc: np.ndarray) -> tuple[float, float, float, float, np.ndarray]:
    """(warm cpu s, warm wall s, cold cpu s, cold wall s, tips) of one pass."""
    t0, c0 = time.perf_counter(), time.process_time()
    e = fm.solve_batch(walk[0], S)
    for D in walk[1:]:
        e = fm.solve_batch(D, S, start=e)
    warm = (time.process_time() - c0, time.perf_counter() - t0)
    t0, c0 = time.perf_counter(), time.process_time()
    ec = fm.solve_batch(Dc, S)
    cold = (time.process_time() - c0, time.perf_counter() - t0)
    assert e.converged.all() and ec.converged.all()
    return warm[0], warm[1], cold[0], cold[1], np.concatenate([e.tip_position, ec.tip_position])


def inputs(seed: int, B: int, steps: int, n: int = 5) -> tuple[np.ndarray, list, np.ndarray]:
    """The benchmark's stiffnesses, warm walk and cold commands (the same for every seed)."""
    rng = np.random.default_rng(seed)
    S = rng.uniform(0.4, 2.5, (B, 3 * n))
    walk = [rng.uniform(0, 60, (B, 3))]
    for _ in range(steps):
        walk.append(np.clip(walk[-1] + rng.uniform(-5, 5, (B, 3)), 0, 170))
    Dc = rng.uniform(0, 170, (B, 3))
    return S, walk, Dc


def worker(root: str, seed: int, B: int, steps: int) -> int:
    """``--worker``: one version's model; each "run" line on stdin answers one pass as JSON.

    ``root`` is the other tree's root (its package imported as ``OLD_NAME``), or ``new`` for
    this checkout. The first answer is the JIT warm-up pass on a two-step walk.
    """
    if root == 'new':
        fm = ForwardModel(5)
    else:
        fm = load_other(Path(root)).ForwardModel(5)
    S, walk, Dc = inputs(seed, B, steps)
    first = True
    for line in sys.stdin:
        if line.strip() != 'run':
            break
        res = run_case(fm, S, walk[:2] if first else walk, Dc)
        first = False
        print(json.dumps({'t': list(res[:4]), 'tips': res[4].tolist()}), flush=True)
    return 0


class Worker:
    """A ``--worker`` process of this script for one version (see :func:`worker`)."""

    def __init__(self, root: str, args: argparse.Namespace):
        cmd = [sys.executable, str(Path(__file__).resolve()), '--worker', root,
               '--seed', str(args.seed), '--batch', str(args.batch), '--steps', str(args.steps)]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, cwd=REPO)

    def run(self) -> tuple[float, float, float, float, np.ndarray]:
        """One pass: (warm cpu s, warm wall s, cold cpu s, cold wall s, tips)."""
        self.proc.stdin.write('run\n')
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f'benchmark worker {self.proc.args[3]} exited '
                             f'(status {self.proc.wait()})')
        r = json.loads(line)
        return (*r['t'], np.asarray(r['tips']))

    def close(self) -> None:
        """Stop the worker."""
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


class InProcess:
    """Both versions in this process (``--in-process``; see the module docstring)."""

    def __init__(self, fm: ForwardModel, args: argparse.Namespace):
        self.fm = fm
        self.S, self.walk, self.Dc = inputs(args.seed, args.batch, args.steps)
        self.first = True

    def run(self) -> tuple[float, float, float, float, np.ndarray]:
        """One pass (the first on a two-step walk: the JIT warm-up)."""
        walk = self.walk[:2] if self.first else self.walk
        self.first = False
        return run_case(self.fm, self.S, walk, self.Dc)

    def close(self) -> None:
        """Nothing to stop."""


def spread(ratios: list[float], seed: int = 0, n_boot: int = 2000) -> dict:
    """Median, quartiles, range and bootstrap 95 % interval of the median of per-rep ratios."""
    r = np.asarray(ratios)
    boot = np.median(np.random.default_rng(seed).choice(r, (n_boot, r.size)), axis=1)
    q1, med, q3 = np.percentile(r, [25, 50, 75])
    return {'median': float(med), 'q1': float(q1), 'q3': float(q3), 'min': float(r.min()),
            'max': float(r.max()), 'median_ci95': [float(np.percentile(boot, 2.5)),
                                                   float(np.percentile(boot, 97.5))]}


def main(argv: list[str] | None = None) -> int:
    """Run the A/B benchmark; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument('--worker', help=argparse.SUPPRESS)   # internal: one version's process
    src.add_argument('--old-ref', help='git commit of this repository to compare against')
    src.add_argument('--old', type=Path, help='root of another tree (holds origami_ros/)')
    ap.add_argument('--cache-dir', type=Path, default=Path('/tmp/origami_ros_ab'),
                    help='where --old-ref exports go (one folder per commit, reused)')
    ap.add_argument('--out', default='out/bench_model_ab.json')
    ap.add_argument('--batch', type=int, default=128)
    ap.add_argument('--steps', type=int, default=20)
    ap.add_argument('--reps', type=int, default=40)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--tip-tol', type=float, default=1e-9,
                    help='largest tip difference new vs old, mm (default 1e-9: a refactor gives '
                         'the same numbers; a change of the Newton path agrees to the '
                         'tolerances only)')
    ap.add_argument('--in-process', action='store_true',
                    help='run both versions in this process (the old method; biased, see above)')
    args = ap.parse_args(argv)
    if args.worker is not None:
        return worker(args.worker, args.seed, args.batch, args.steps)

    if args.old_ref is not None:
        old_root, old_sha = extract_ref(args.old_ref, args.cache_dir.resolve())
    else:
        old_root, old_sha = args.old.resolve(), None
    load_before = os.getloadavg()
    n, B = 5, args.batch
    if args.in_process:
        old = load_other(old_root)
        runners = {'old': InProcess(old.ForwardModel(n), args),
                   'new': InProcess(ForwardModel(n), args)}
    else:
        runners = {'old': Worker(str(old_root), args), 'new': Worker('new', args)}
    tips = {}
    for name, rn in runners.items():          # JIT load / compile, outside the timings
        tips[name] = rn.run()[4]
    t = {name: {key: [] for key in CASES} for name in runners}
    for rep in range(args.reps):
        order = ('old', 'new') if rep % 2 == 0 else ('new', 'old')
        for name in order:
            wc, ww, cc, cw, tips[name] = runners[name].run()
            for key, v in zip(CASES, (wc, ww, cc, cw)):
                t[name][key].append(v)
        speed = {c: t['old'][f'{c}_cpu'][-1] / t['new'][f'{c}_cpu'][-1] for c in ('warm', 'cold')}
        print(f"rep {rep + 1:2d}: speed new/old (CPU time) warm {speed['warm']:.3f}, "
              f"cold {speed['cold']:.3f}", flush=True)
    for rn in runners.values():
        rn.close()
    tip_diff = float(np.abs(tips['new'] - tips['old']).max())
    n_warm, n_cold = B * args.steps, B
    res = {'machine': {'cores': os.cpu_count(), 'cpu': cpu_model(),
                       'numba_threads': numba.get_num_threads(), 'nice': os.nice(0),
                       'load_avg_before': load_before, 'load_avg_after': os.getloadavg()},
           'command': ' '.join(['benchmarks/bench_model_ab.py'] + sys.argv[1:]
                               if argv is None else argv),
           'new': str(Path(origami_ros.__file__).parent), 'old': str(old_root),
           'old_ref': args.old_ref, 'old_sha': old_sha,
           'batch': B, 'warm_steps': args.steps, 'reps': args.reps, 'order': 'ABBA',
           'processes': 'one' if args.in_process else 'one worker per version',
           'max_tip_difference_mm': tip_diff, 'times_s': t}
    for case, count in (('warm', n_warm), ('cold', n_cold)):
        for clock in ('cpu', 'wall'):
            key = f'{case}_{clock}'
            med = {name: statistics.median(t[name][key]) for name in runners}
            res[f'{key}_eq_per_s'] = {name: count / med[name] for name in runners}
            res[f'{key}_speed_new_over_old'] = med['old'] / med['new']
            per_rep = [a / b for a, b in zip(t['old'][key], t['new'][key])]
            res[f'{key}_speed_per_rep'] = per_rep
            res[f'{key}_speed_spread'] = spread(per_rep, args.seed)
    m = res['machine']
    print(f"machine: {m['cores']} cores, {m['cpu']}, numba threads {m['numba_threads']}, "
          f"nice {m['nice']}, load {m['load_avg_before'][0]:.2f} -> {m['load_avg_after'][0]:.2f}")
    print(f"{'case':10s} {'old eq/s':>9s} {'new eq/s':>9s} {'new/old':>8s} "
          f"{'rep median [95% CI]':>22s} {'quartiles':>13s} {'range':>13s}")
    for key in CASES:
        r = res[f'{key}_eq_per_s']
        sp = res[f'{key}_speed_spread']
        print(f"{key:10s} {r['old']:9.0f} {r['new']:9.0f} {res[f'{key}_speed_new_over_old']:8.3f} "
              f"{sp['median']:7.3f} [{sp['median_ci95'][0]:.3f}, {sp['median_ci95'][1]:.3f}] "
              f"{sp['q1']:6.3f}-{sp['q3']:.3f} {sp['min']:6.3f}-{sp['max']:.3f}")
    print(f'largest tip difference new vs old: {tip_diff:.2e} mm')
    write_report(res, args.out)
    if tip_diff > args.tip_tol:
        print('the two versions disagree at the tip', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
