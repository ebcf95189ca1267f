"""Copy a trained checkpoint into ``checkpoints/`` for shipping, without its bulky history.

    python tools/ship_checkpoint.py runs/sweep/one_obstacle/coopt_mb/seed0 \
        checkpoints/one_obstacle/coopt

Everything of the checkpoint is copied except ``tensorboard/`` and ``history/`` (policy
snapshots); ``evals.csv`` (the run's evaluation history) and ``command.txt`` stay. The copy is
written beside the destination and swapped in atomically (``write_atomic``).
"""
from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from origami_ros.coopt.checkpoint import CARRIED, is_complete, write_atomic


def ship(src: Path, dst: Path) -> None:
    """Copy checkpoint ``src`` to ``dst`` without TensorBoard logs and policy snapshots.

    Raises:
        SystemExit: ``src`` is not a complete checkpoint.
    """
    if not is_complete(src):
        raise SystemExit(f'{src} is not a complete checkpoint')

    def writer(d: Path) -> None:
        for f in sorted(src.iterdir()):
            if f.is_file():
                shutil.copy2(f, d / f.name)

    if dst.exists():                  # the old copy's logs must not be carried into the new one
        for name in CARRIED:
            shutil.rmtree(dst / name, ignore_errors=True)
    write_atomic(dst, writer)


def main() -> int:
    """Command line: SRC DST."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('src', type=Path)
    ap.add_argument('dst', type=Path)
    args = ap.parse_args()
    ship(args.src, args.dst)
    size = sum(f.stat().st_size for f in args.dst.iterdir()) / 1e6
    print(f'shipped {args.src} -> {args.dst} ({size:.2f} MB)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
