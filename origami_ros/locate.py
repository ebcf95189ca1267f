"""Find the package's data (config/, checkpoints/) without the ament index.

Wheel-only machines have no ``AMENT_PREFIX_PATH``, so the package looks, in order, at
``$ORIGAMI_ROS_CONFIG_DIR``, the source tree (``<repo>/config``, for ``python -m``
and editable installs), and ``<prefix>/share/origami_ros/config`` for every prefix
above the installed package (covers ``pip install .`` into a venv and colcon's
``install/origami_ros``).

Checkpoints are looked for, in order, in ``$ORIGAMI_ROS_CHECKPOINTS_DIR``; ``<repo>/checkpoints``
of a source checkout; ``<prefix>/share/origami_ros/checkpoints`` above the installed package
(colcon ``install/origami_ros``, a venv); ``./checkpoints`` of the current directory.
"""
from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

_PKG = Path(__file__).resolve().parent


def _candidates(sub: str):
    yield _PKG.parent / sub                      # source tree
    for parent in _PKG.parents:                   # .../lib/python3.x/site-packages/origami_ros
        yield parent / 'share' / 'origami_ros' / sub
    yield Path(sys.prefix) / 'share' / 'origami_ros' / sub


def config_dir() -> Path:
    """Directory holding the package's YAML configuration."""
    env = os.environ.get('ORIGAMI_ROS_CONFIG_DIR')
    if env:
        p = Path(env)
        if not (p / 'model.yaml').is_file():
            raise FileNotFoundError(f'ORIGAMI_ROS_CONFIG_DIR={env} has no model.yaml')
        return p
    for c in _candidates('config'):
        if (c / 'model.yaml').is_file():
            return c
    raise FileNotFoundError('origami_ros config/ not found (set ORIGAMI_ROS_CONFIG_DIR)')


def read_yaml_file(path: str | os.PathLike, what: str, mapping: bool = True) -> Any:
    """The YAML document of a user's file; ``what`` names the file in the errors.

    Args:
        path: the file.
        what: e.g. ``'arm file'``, ``'plan file'``.
        mapping: the document must be a mapping (or empty: None).

    Raises:
        FileNotFoundError: no such file.
        ValueError: not valid YAML, or not a mapping.
    """
    p = Path(path).expanduser()
    if not p.is_file():
        raise FileNotFoundError(f'{what} {p} does not exist')
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f'{what} {p} is not valid YAML: {e}') from e
    if mapping and data is not None and not isinstance(data, dict):
        raise ValueError(f'{what} {p} must be a YAML mapping')
    return data


def load_config(name: str) -> dict:
    """Load ``config/<name>.yaml`` as a dict."""
    with open(config_dir() / f'{name}.yaml') as f:
        return yaml.safe_load(f) or {}


def config_defaults(name: str, section: str | None = None) -> Callable[[type], type]:
    """A class decorator, written under ``@dataclass``: the fields' defaults from a config file.

    Every annotated field's default is the value of the same key in ``config/<name>.yaml`` (in
    its ``section``), read once when the class is defined, so the file is the one place the
    values are written; a YAML list becomes a tuple.

    Raises:
        ValueError: the file (section) lacks a field's key.
    """
    def put(cls: type) -> type:
        values = load_config(name)
        if section is not None:
            values = values.get(section) or {}
        where = f'config/{name}.yaml' + (f' {section}' if section else '')
        for key in cls.__annotations__:
            if key not in values:
                raise ValueError(f'{where}: no {key} (the default of {cls.__name__}.{key})')
            v = values[key]
            setattr(cls, key, tuple(v) if isinstance(v, list) else v)
        return cls
    return put


def repo_root() -> Path | None:
    """The source checkout, when running from one (else None)."""
    root = _PKG.parent
    return root if (root / 'package.xml').is_file() else None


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
