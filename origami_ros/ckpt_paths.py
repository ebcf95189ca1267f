"""Where the shipped checkpoints are (no ament index needed).

Looked for, in order: ``$ORIGAMI_ROS_CHECKPOINTS_DIR``; ``<repo>/checkpoints`` of a source
checkout; ``<prefix>/share/origami_ros/checkpoints`` above the installed package (colcon
``install/origami_ros``, a venv); ``./checkpoints`` of the current directory.
(Kept apart from :mod:`origami_ros.paths`, which the lead owns; it may move there.)
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

_PKG = Path(__file__).resolve().parent

__all__ = ['checkpoint_candidates', 'checkpoints_dir', 'default_checkpoint']


def checkpoint_candidates() -> list[Path]:
    """Folders that may hold the checkpoints, in the order they are tried."""
    out: list[Path] = []
    env = os.environ.get('ORIGAMI_ROS_CHECKPOINTS_DIR')
    if env:
        out.append(Path(env).expanduser())
    out.append(_PKG.parent / 'checkpoints')
    for parent in _PKG.parents:
        out.append(parent / 'share' / 'origami_ros' / 'checkpoints')
    out.append(Path(sys.prefix) / 'share' / 'origami_ros' / 'checkpoints')
    out.append(Path.cwd() / 'checkpoints')
    seen, uniq = set(), []
    for p in out:
        if p not in seen:
            seen.add(p)
            uniq.append(p)
    return uniq


def checkpoints_dir() -> Path:
    """The first existing checkpoints directory (``FileNotFoundError`` if none)."""
    env = os.environ.get('ORIGAMI_ROS_CHECKPOINTS_DIR')
    if env and not Path(env).expanduser().is_dir():
        raise FileNotFoundError(f'ORIGAMI_ROS_CHECKPOINTS_DIR={env} is not a directory')
    for c in checkpoint_candidates():
        if c.is_dir():
            return c
    raise FileNotFoundError('no checkpoints/ directory found (looked in: '
                            + ', '.join(str(c) for c in checkpoint_candidates()) + ')')


def default_checkpoint(task: str = 'one_obstacle', design: str = 'coopt') -> Path | None:
    """``<checkpoints>/<task>/<design>`` if it holds a checkpoint (design.json), else None."""
    for c in checkpoint_candidates():
        p = c / task / design
        if (p / 'design.json').is_file():
            return p
    return None
