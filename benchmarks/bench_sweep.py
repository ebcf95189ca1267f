"""Per-trial cost of ``origami-sweep`` on local Ray with 1 and 2 workers (for sizing a cluster).

Two identical short trials (``S4``, ``one_obstacle``, ``--steps`` steps each, evaluation off) run
as one sweep with ``workers=1``, then as a fresh sweep with ``workers=2``. Reported per setting:
the sweep's wall time (Ray start-up and the report included) and each trial's own wall time
(``sweep_state.json``: process start-up, training, final checkpoint), plus the machine's load
average at the start (this 2-core machine is shared, so say how loaded it was).

    python benchmarks/bench_sweep.py --steps 32768 --out out/bench_sweep.json
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import yaml

from origami_ros.cli.sweep import main as sweep_main


def run(workers: int, steps: int, root: Path) -> dict:
    """One 2-trial sweep with ``workers`` local Ray workers; wall times in seconds."""
    cfg = {'out': str(root / f'runs_w{workers}'), 'results': str(root / f'docs_w{workers}'),
           'workers': workers, 'tasks': {'one_obstacle': {'timesteps': steps}},
           'methods': {'S4': {'seeds': [0, 1]}},
           'train_args': ['--set', 'evaluation.every=0', '--set', 'evaluation.snapshot_every=0',
                          '--checkpoint-every', str(10 * steps)]}
    path = root / f'sweep_w{workers}.yaml'
    path.write_text(yaml.safe_dump(cfg))
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    rc = sweep_main([str(path)])
    wall = time.perf_counter() - t0
    state = json.loads((Path(cfg['out']) / 'sweep_state.json').read_text())
    trials = {k: round(v['wall_s'], 2) for k, v in state.items()}
    return {'workers': workers, 'exit_status': rc, 'load_avg_1min_at_start': load,
            'sweep_wall_s': round(wall, 2), 'trial_wall_s': trials,
            'steps_per_trial': steps}


def main() -> int:
    """Run both settings, print and write the JSON report."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--steps', type=int, default=32768)
    ap.add_argument('--out', default='out/bench_sweep.json')
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [run(w, args.steps, Path(tmp)) for w in (1, 2)]
    report = {'machine': f'{platform.node()} ({os.cpu_count()} cores, shared with other work)',
              'results': rows}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
