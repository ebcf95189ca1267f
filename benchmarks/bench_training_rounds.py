#!/usr/bin/env python3
"""Training / null-env PPO over several rounds: per-round ratios, their median, pooled CPU.

    NUMBA_NUM_THREADS=1 nice -n 10 python benchmarks/bench_training_rounds.py \
        [--rounds 3] [--steps 262144] [--checkpoint-every N] [--out out/bench_training_rounds.json]

(the same as ``bench_training.py --rounds R``). One round is one ``origami-train`` run (the
training side of ``bench_training.py``) and one SB3 PPO run on the zero-cost env (its null side),
each in a **fresh process** of ``bench_training.py --side training|null``, in the order
training, null in odd rounds and null, training in even ones (ABBA: a linear drift of the shared
machine's speed hits both sides alike over two rounds).

Why fresh processes rather than alternating the two runs in one process: ``origami-train`` is
one run per process for a user, and what it pays once (numba's first kernel load, matplotlib's
import for the curve plot: ~1.5 CPU s) would be paid only by the first training run of a
process, flattering every later round; each null run likewise starts from the same state (the
imports done, torch's optimiser stack loaded, as ``bench_training.py`` does before timing
either side). Process start-up (the imports) is outside both sides' timing, as before.

Why rounds: the PPO updates, the same work on both sides, vary by +-20 % from run to run on
this shared host (5.4-8.0 CPU s per 65,536 steps, docs/performance.md "Training"), and one
pair's ratio moves with them. Reported, for the whole run (``ratio_to_null_ppo_cpu``: the null's
``learn()`` over the training run from argument parsing to checkpoint; ``ratio_run_cpu``: the
null over the same scope) and for the loop (``ratio_loop_cpu``: rollouts + updates only):
each round's ratio, their median, the ratio of the CPU summed over all rounds (``pooled``, least
moved by one noisy run) and ``common_updates``: the pooled ratio with both sides' PPO update
CPU replaced by its mean over all 2R runs (the updates are the same work on both sides, so
their spread is noise; what is left is the env's, co-optimisation's and the rollouts' own);
``*_update_normalised``: each side's CPU counted in units of its own PPO update CPU (the
updates are the same work, so their CPU gauges how fast the shared machine ran that side:
when it runs one side 15 % slower, every phase of it is slower alike; these ratios stay, and
equal the plain ones when both sides' updates took the same CPU); and each phase's CPU s per
round: the training side's
rollouts, updates and the rest (start-up, final evaluation, checkpoint), the null's rollouts
and updates. CPU time (process time, all threads) is the figure; wall-time ratios are in the
per-run records. Writes JSON (every run's record included) and prints a table.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
RATIOS = ('ratio_to_null_ppo_cpu', 'ratio_run_cpu', 'ratio_loop_cpu')
NORMALISED = ('ratio_to_null_ppo_cpu_update_normalised', 'ratio_loop_cpu_update_normalised')


def one_run(side: str, steps: int, checkpoint_every: int | None = None) -> dict:
    """One ``bench_training.py --side`` run in a fresh process; its JSON record.

    ``checkpoint_every``: passed on as ``--checkpoint-every``; None: ``bench_training.py``'s
    default (the final checkpoint only).
    """
    ck = [] if checkpoint_every is None else ['--checkpoint-every', str(checkpoint_every)]
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / 'run.json'
        subprocess.run([sys.executable, str(HERE / 'bench_training.py'), '--side', side,
                        '--steps', str(steps), *ck, '--out', str(out)], check=True,
                       stdout=subprocess.DEVNULL)
        return json.loads(out.read_text())


def pair_figures(tr: dict, nu: dict) -> dict:
    """CPU s of each phase and the three CPU ratios of one (training, null) pair."""
    tp, npp = tr['phases'], nu['phases']
    f = {'training_cpu_s': tr['cpu_s'], 'training_rollout_cpu_s': tp['rollout_cpu_s'],
         'training_update_cpu_s': tp['update_cpu_s'],
         'training_other_cpu_s': tr['cpu_s'] - tp['rollout_cpu_s'] - tp['update_cpu_s'],
         'null_learn_cpu_s': nu['cpu_s'], 'null_run_cpu_s': nu['run_cpu_s'],
         'null_rollout_cpu_s': npp['rollout_cpu_s'], 'null_update_cpu_s': npp['update_cpu_s']}
    f['training_loop_cpu_s'] = f['training_rollout_cpu_s'] + f['training_update_cpu_s']
    f['null_loop_cpu_s'] = f['null_rollout_cpu_s'] + f['null_update_cpu_s']
    f['ratio_to_null_ppo_cpu'] = f['null_learn_cpu_s'] / f['training_cpu_s']
    f['ratio_run_cpu'] = f['null_run_cpu_s'] / f['training_cpu_s']
    f['ratio_loop_cpu'] = f['null_loop_cpu_s'] / f['training_loop_cpu_s']
    # each side in units of its own update CPU (bench_training.update_normalised)
    tu, nuu = f['training_update_cpu_s'], f['null_update_cpu_s']
    f[NORMALISED[0]] = (f['null_learn_cpu_s'] / nuu) / (f['training_cpu_s'] / tu)
    f[NORMALISED[1]] = (f['null_loop_cpu_s'] / nuu) / (f['training_loop_cpu_s'] / tu)
    return f


def summarise(pairs: list[dict]) -> dict:
    """Per-round ratios, their median, the pooled (summed-CPU) and common-update ratios."""
    tot = {k: sum(p[k] for p in pairs) for k in pairs[0] if k.endswith('_cpu_s')}
    pooled = {'ratio_to_null_ppo_cpu': tot['null_learn_cpu_s'] / tot['training_cpu_s'],
              'ratio_run_cpu': tot['null_run_cpu_s'] / tot['training_cpu_s'],
              'ratio_loop_cpu': tot['null_loop_cpu_s'] / tot['training_loop_cpu_s']}
    # the PPO updates are the same work on both sides: with both sides' update CPU replaced by
    # the mean over all 2R runs, what is left of the ratio's spread is the env's and
    # co-optimisation's own (and the rollouts' policy passes)
    u = (tot['training_update_cpu_s'] + tot['null_update_cpu_s']) / (2 * len(pairs))
    tr_rest = (tot['training_cpu_s'] - tot['training_update_cpu_s']) / len(pairs)
    common = {'ratio_to_null_ppo_cpu': ((tot['null_learn_cpu_s'] - tot['null_update_cpu_s'])
                                        / len(pairs) + u) / (tr_rest + u),
              'ratio_run_cpu': ((tot['null_run_cpu_s'] - tot['null_update_cpu_s']) / len(pairs)
                                + u) / (tr_rest + u),
              'ratio_loop_cpu': (tot['null_rollout_cpu_s'] / len(pairs) + u)
              / (tot['training_rollout_cpu_s'] / len(pairs) + u)}
    return {k: {'rounds': [round(p[k], 4) for p in pairs],
                'median': round(statistics.median(p[k] for p in pairs), 4),
                'pooled': round(pooled[k], 4), 'common_updates': round(common[k], 4)}
            for k in RATIOS} | {
        k: {'rounds': [round(p[k], 4) for p in pairs],
            'median': round(statistics.median(p[k] for p in pairs), 4),
            'pooled': round(((tot['null_learn_cpu_s'] if k == NORMALISED[0]
                              else tot['null_loop_cpu_s']) / tot['null_update_cpu_s'])
                            / ((tot['training_cpu_s'] if k == NORMALISED[0]
                                else tot['training_loop_cpu_s'])
                               / tot['training_update_cpu_s']), 4)}
        for k in NORMALISED} | {'update_cpu_s_mean_all_runs': round(u, 3),
                                'update_cpu_s_spread_all_runs': [
                                    round(min(min(p['training_update_cpu_s'],
                                                  p['null_update_cpu_s']) for p in pairs), 3),
                                    round(max(max(p['training_update_cpu_s'],
                                                  p['null_update_cpu_s']) for p in pairs), 3)]} | {
        'phases_cpu_s': {k: [round(p[k], 3) for p in pairs] for k in tot},
        'phases_cpu_s_median': {k: round(statistics.median(p[k] for p in pairs), 3)
                                for k in tot}}


def rounds(steps: int, n: int, out: str | Path, checkpoint_every: int | None = None) -> int:
    """Run ``n`` ABBA rounds of ``steps`` steps (module docstring); write JSON to ``out``.

    ``checkpoint_every``: the training side's periodic checkpoints (``bench_training.py``'s
    ``--checkpoint-every``; None: its default; the null side saves once, at its end).
    """
    from _report import cpu_model, write_report  # noqa: PLC0415
    runs: list[dict] = []
    pairs = []
    load0 = os.getloadavg()
    for r in range(1, n + 1):
        order = ('training', 'null') if r % 2 else ('null', 'training')
        rec = {side: one_run(side, steps, checkpoint_every) for side in order}
        p = pair_figures(rec['training'], rec['null'])
        pairs.append(p)
        runs.append({'round': r, 'order': list(order), **rec})
        print(f"round {r} ({' then '.join(order)}): whole {p['ratio_to_null_ppo_cpu']:.3f}, "
              f"loop {p['ratio_loop_cpu']:.3f}; training rollouts "
              f"{p['training_rollout_cpu_s']:.1f} / updates {p['training_update_cpu_s']:.1f} "
              f"/ other {p['training_other_cpu_s']:.1f} CPU s, null rollouts "
              f"{p['null_rollout_cpu_s']:.1f} / updates {p['null_update_cpu_s']:.1f}; load "
              f"{rec[order[0]]['load_avg_before'][0]:.2f} -> "
              f"{rec[order[1]]['load_avg'][0]:.2f}", flush=True)
    res = {'steps': steps, 'rounds': n, 'order': 'ABBA, a fresh process per run',
           'checkpoint_every': checkpoint_every,
           **summarise(pairs), 'cpu': cpu_model(), 'cores': os.cpu_count(),
           'numba_threads': os.environ.get('NUMBA_NUM_THREADS'), 'load_avg_before': load0,
           'load_avg': os.getloadavg(), 'runs': runs}
    for k in RATIOS + NORMALISED:
        common = res[k].get('common_updates')
        print(f"{k:40s} median {res[k]['median']:.3f}  pooled {res[k]['pooled']:.3f}  "
              + (f'common updates {common:.3f}  ' if common is not None else '')
              + f"rounds {' '.join(f'{x:.3f}' for x in res[k]['rounds'])}")
    print(f"load {load0[0]:.2f} -> {res['load_avg'][0]:.2f}")
    write_report(res, out)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the rounds (module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rounds', type=int, default=3)
    ap.add_argument('--steps', type=int, default=262144)
    ap.add_argument('--out', default='out/bench_training_rounds.json')
    ap.add_argument('--checkpoint-every', type=int, default=None,
                    help='the training side\'s periodic checkpoints, steps (default: only the '
                         'final one; 0: origami-train\'s default, config/training.yaml)')
    args = ap.parse_args(argv)
    if args.rounds < 1 or args.steps < 8192:
        ap.error('--rounds must be >= 1 and --steps >= 8192 (one rollout of 64 x 128 steps)')
    return rounds(args.steps, args.rounds, args.out, args.checkpoint_every)


if __name__ == '__main__':
    sys.exit(main())
