"""What the episode recorder writes about a file besides its messages (pure: no rclpy).

``docs/episode_recorder.md``: the file names (:func:`next_episode_path`) and the
``origami_episode`` metadata record, which says whether the file starts mid-episode
(:func:`first_tendons_mm`, :func:`episode_start_metadata`).
"""
from __future__ import annotations

from collections.abc import Sequence
from datetime import datetime
from pathlib import Path


def first_tendons_mm(names: Sequence[str], positions: Sequence[float]) -> list[float]:
    """The three tendon displacements (mm) of a ``joint_states`` message (m; absent: 0)."""
    pos = dict(zip(names, positions))
    return [float(pos.get(f'tendon_{k}', 0.0)) * 1e3 for k in (1, 2, 3)]


def episode_start_metadata(first_mm: Sequence[float] | None,
                           mid_episode_mm: float) -> dict[str, str]:
    """The ``origami_episode`` record of a file whose first displacements are ``first_mm``.

    Args:
        first_mm: the tendon displacements (mm) of the file's first ``joint_states``; None
            when it has none.
        mid_episode_mm: a tendon pulled by more than this means the episode began earlier.

    Returns:
        ``starts_mid_episode`` (``true`` / ``false`` / ``unknown``), the displacements, the
        reason.
    """
    if first_mm is None:
        return {'starts_mid_episode': 'unknown',
                'reason': 'no joint_states in the file'}
    mid = max(first_mm) > mid_episode_mm
    return {'starts_mid_episode': 'true' if mid else 'false',
            'first_tendon_displacement_mm': ', '.join(f'{v:.3f}' for v in first_mm),
            'reason': (f'the first joint_states show a tendon pulled by more than '
                       f'{mid_episode_mm:g} mm: the episode began before this '
                       f'file (recorder restarted during it)') if mid else
                      'the tendons were released when the file began'}


def next_episode_path(output_dir: str | Path, prefix: str, index: int) -> tuple[Path, int]:
    """The next free ``<output_dir>/<prefix>_<YYYYmmdd-HHMMSS>_<index>.mcap`` (directory made).

    Args:
        output_dir: where the files go (``~`` expanded).
        prefix: the file prefix.
        index: the first index to try.

    Returns:
        The path (neither it nor its ``.partial`` exists) and the index after the one it took.
    """
    d = Path(output_dir).expanduser()
    d.mkdir(parents=True, exist_ok=True)
    stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
    while True:
        p = d / f'{prefix}_{stamp}_{index:03d}.mcap'
        index += 1
        if not p.exists() and not p.with_name(p.name + '.partial').exists():
            return p, index
