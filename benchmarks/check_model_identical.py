#!/usr/bin/env python3
"""Whether this checkout's forward model gives bit for bit the numbers of another commit's.

    PYTHONPATH=. python benchmarks/check_model_identical.py --old-ref main

Imports the other tree as ``bench_model_ab.py`` does (``--old-ref`` exported to
``--cache-dir``) and compares every field of the ``Equilibrium`` results (chords, angles,
tensions, poses, energy, iterations, the carried joint terms, ...) with ``np.array_equal``, on:
a warm walk (5 modules, batch 256, 20 steps of <= 5 mm), cold solves from the straight arm,
per-arm force limits and kappas (one parameter row per arm), small batches (one thread) and
``follow_rows`` (the cases and fields the other version has). Prints the largest difference of
each field that differs; exit status 1 if any.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
from bench_model_ab import extract_ref, load_other

from origami_ros.model import Equilibrium, ForwardModel


def compare(tag: str, a: Equilibrium, b: Equilibrium) -> int:
    """Number of fields of Equilibrium ``a`` and ``b`` that differ (printed)."""
    bad = 0
    for f in fields(a):
        if not hasattr(b, f.name):      # a field the other version does not have
            continue
        x, y = np.asarray(getattr(a, f.name)), np.asarray(getattr(b, f.name))
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=True):
            diff = (np.abs(x.astype(float) - y.astype(float)).max()
                    if x.shape == y.shape else 'shape')
            print(f'{tag}: {f.name} differs (largest difference {diff})')
            bad += 1
    return bad


def cases(fm: ForwardModel, seed: int = 0) -> list:
    """The results of every case for one model."""
    rng = np.random.default_rng(seed)
    B = 256
    S = rng.uniform(0.4, 2.5, (B, 15))
    out = []
    e = fm.solve_batch(rng.uniform(0, 60, (B, 3)), S)
    out.append(('walk start', e))
    D = e.command
    for _ in range(20):
        D = np.clip(D + rng.uniform(-5, 5, (B, 3)), 0, 170)
        e = fm.solve_batch(D, S, start=e)
    out.append(('walk end', e))
    out.append(('cold', fm.solve_batch(rng.uniform(0, 170, (B, 3)), S)))
    fl = rng.uniform(0.5, 1.5, B) * fm.params.force_limit
    ka = rng.uniform(0.5, 1.5, B) * fm.params.kappa
    out.append(('per-arm', fm.solve_batch(rng.uniform(0, 120, (B, 3)), S, force_limit=fl,
                                          kappa=ka)))
    small = fm.solve_batch(rng.uniform(0, 120, (7, 3)), S[:7])
    out.append(('small', small))
    out.append(('small warm', fm.solve_batch(small.command + 3.0, S[:7], start=small)))
    out.append(('single', fm.solve(np.array([40.0, 10.0, 0.0]), S[0])))
    if not hasattr(fm, 'follow_rows'):   # older versions
        return out
    paths = np.clip(e.command[:, None, :] + np.cumsum(rng.uniform(-4, 4, (B, 6, 3)), axis=1),
                    0, 170)
    paths[:, 0] = e.command
    moving = rng.uniform(size=(B, 6)) < 0.8
    fin, conv = fm.follow_rows(paths, S, moving, e)
    out.append(('follow_rows', fin))
    return out


def main() -> int:
    """Run the comparison; returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--old-ref', required=True)
    ap.add_argument('--cache-dir', type=Path, default=Path('/tmp/origami_ros_ab'))
    args = ap.parse_args()
    root, sha = extract_ref(args.old_ref, args.cache_dir.resolve())
    old = load_other(root)
    bad = 0
    n = 0
    new_cases = dict(cases(ForwardModel(5)))
    for tag, b in cases(old.ForwardModel(5)):
        bad += compare(tag, new_cases[tag], b)
        n += 1
    print(f'{n} cases against {args.old_ref} ({sha[:12]}): '
          + ('bit for bit identical' if bad == 0 else f'{bad} fields differ'))
    return 1 if bad else 0


if __name__ == '__main__':
    sys.exit(main())
