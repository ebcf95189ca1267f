"""A checkpoint's ``design.json``: read it, check it against the arm (cheap: no torch import)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from origami_ros.locate import default_checkpoint
from origami_ros.node_support.process import StartupError

__all__ = ['read_design_json', 'load_design_stiffness', 'read_checkpoint_design',
           'check_checkpoint_arm', 'open_policy_checkpoint', 'CheckpointDesign']


class CheckpointDesign:
    """What a loaded policy says about its checkpoint, from its ``design`` (``design.json``)."""

    design: dict

    @property
    def n_modules(self) -> int:
        """Number of modules of the arm it was trained for."""
        return int(self.design['n_modules'])

    @property
    def task(self) -> str:
        """The task it was trained on."""
        return self.design['task']

    @property
    def stiffness(self) -> np.ndarray:
        """The final design (3N,)."""
        return np.asarray(self.design['stiffness'], dtype=np.float64)

    def checked_observation(self, obs: np.ndarray) -> tuple[np.ndarray, bool]:
        """``(obs as float32, whether it was a single one)``, checked against ``obs_size``.

        Raises:
            ValueError: wrong length, NaN or infinity in the observation.
        """
        obs = np.asarray(obs, dtype=np.float32)
        single = obs.ndim == 1
        if obs.shape[-1] != self.obs_size:
            raise ValueError(f'observation has {obs.shape[-1]} entries, the checkpoint expects '
                             f'{self.obs_size}')
        if not np.all(np.isfinite(obs)):
            raise ValueError('observation contains NaN or infinity')
        return obs, single


def read_design_json(path: str | Path) -> dict:
    """A checkpoint's ``design.json``; ``path`` is the file or its checkpoint directory.

    Raises ``FileNotFoundError`` (missing) or ``ValueError`` (not a JSON object) with a clear text.
    """
    p = Path(path).expanduser()
    f = p / 'design.json' if p.is_dir() else p
    if not f.is_file():
        if not p.exists():
            raise FileNotFoundError(f'checkpoint directory {p} does not exist')
        raise FileNotFoundError(f'checkpoint {p} has no design.json (not a checkpoint directory?)')
    try:
        d = json.loads(f.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f'{f}: design.json is not valid JSON: {e}') from None
    if not isinstance(d, dict):
        raise ValueError(f'{f}: design.json is not a JSON object')
    return d


def load_design_stiffness(path: str | Path) -> np.ndarray:
    """Stiffness array of a checkpoint design.

    Args:
        path: ``design.json`` or the checkpoint directory holding it.

    Returns:
        The design's stiffness values, shape (3N,), model units.

    Raises:
        OSError: the file is missing.
        KeyError: it has no ``stiffness``.
        ValueError: the stiffness is empty or not finite numbers.
    """
    data = read_design_json(path)
    p = Path(path).expanduser()
    if 'stiffness' not in data:
        raise KeyError(f"design file {p} has no key 'stiffness'")
    s = np.asarray(data['stiffness'], dtype=float).reshape(-1)
    if s.size == 0 or not np.isfinite(s).all():
        raise ValueError(f"design file {p}: 'stiffness' must be finite numbers")
    return s


def read_checkpoint_design(path: str | Path) -> dict:
    """``design.json`` of a checkpoint directory (``OSError``/``ValueError`` with a clear text)."""
    p = Path(path).expanduser()
    if not p.is_dir():
        raise OSError(f'checkpoint directory {p} does not exist')
    d = read_design_json(p)
    for k in ('n_modules', 'obs_size', 'task', 'stiffness'):
        if k not in d:
            raise ValueError(f"checkpoint {p}: design.json has no '{k}'")
    return d


def check_checkpoint_arm(design: dict, n_modules: int, obs_size: int,
                         path: str | Path = '') -> None:
    """Raise ``ValueError`` if a checkpoint was trained for another arm."""
    where = f'checkpoint {path}' if path else 'checkpoint'
    if int(design['n_modules']) != int(n_modules):
        raise ValueError(f'{where} was trained for a {design["n_modules"]}-module arm, but this '
                         f'arm has n_modules = {n_modules}; use a checkpoint trained for '
                         f'{n_modules} modules or set n_modules to {design["n_modules"]}')
    if int(design['obs_size']) != int(obs_size):
        raise ValueError(f'{where} expects observations of size {design["obs_size"]}, the '
                         f'{n_modules}-module arm gives {obs_size}')
    s = np.asarray(design['stiffness'], dtype=np.float64).reshape(-1)
    if s.size != 3 * int(n_modules):
        raise ValueError(f'{where}: its design has {s.size} stiffnesses, the {n_modules}-module '
                         f'arm has {3 * int(n_modules)} VSJs')


def open_policy_checkpoint(checkpoint: str, n_modules: int) -> tuple[str, dict, object, int]:
    """The checkpoint ``policy_node`` runs, checked against the arm, and its task.

    Args:
        checkpoint: the directory (the parameter), or empty for the shipped
            ``checkpoints/one_obstacle/coopt``.
        n_modules: the arm's modules.

    Returns:
        ``(directory, design, task, hint size)``: the hint size is the any-goal observation's
        plan hint (0 for a fixed-goal checkpoint).

    Raises:
        StartupError: no checkpoint, one for another arm, an unknown task (the text says which).
    """
    from origami_ros.envs.tasks import load_task, observation_size  # noqa: PLC0415 - numba
    ckpt = checkpoint
    if not ckpt:
        found = default_checkpoint('one_obstacle', 'coopt')
        if found is None:
            raise StartupError('parameter checkpoint is empty and the shipped checkpoint '
                               'checkpoints/one_obstacle/coopt was not found; give '
                               '-p checkpoint:=<directory>')
        ckpt = str(found)
    try:
        design = read_checkpoint_design(ckpt)
        hint_n = int(design.get('hint_size', 0)) if design.get('any_goal') else 0
        check_checkpoint_arm(design, n_modules, observation_size(n_modules) + hint_n, ckpt)
    except (OSError, ValueError) as e:
        raise StartupError(f'parameter checkpoint = {ckpt} refused: {e}') from None
    try:
        task = load_task(design['task'], n_modules)
    except (ValueError, KeyError) as e:
        raise StartupError(f'checkpoint {ckpt}: task {design.get("task")!r}: {e}') from None
    return ckpt, design, task, hint_n
