"""Checkpoint directories: atomic writing, loading, and a deterministic policy for inference.

A checkpoint directory holds ``policy.zip`` (``PPO.save``), ``vecnormalize.pkl``
(``VecNormalize.save``), ``design.json`` (``stiffness`` = final design, ``mean``, ``std``,
``task``, ``n_modules``, ``obs_size``), ``config.yaml`` (the configuration it ran with),
``curve.csv`` / ``curve.png`` (episode return against steps), ``command.txt``, optionally
``coopt_state.pt`` (design distribution + optimiser, for resuming), and ``manifest.json``
(written last: file list and step count). ``tensorboard/`` logs and ``history/`` (policy
snapshots, see ``origami-train``) live beside them and are carried over by every swap.

Atomicity: everything is written into ``DIR.staging``, the TensorBoard folder is moved into
it, then ``DIR`` is renamed to ``DIR.previous``, ``DIR.staging`` to ``DIR``, and
``DIR.previous`` is deleted. An interruption leaves either the old complete checkpoint
(``DIR`` or, in the instant between the two renames, ``DIR.previous``, which
:func:`recover` puts back) or the new complete one, never a mixture.
"""
from __future__ import annotations

import pickle
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from origami_ros.control.design_file import CheckpointDesign, read_design_json

CARRIED = ('tensorboard', 'history')   # folders a swap moves into the new checkpoint
REQUIRED = ('policy.zip', 'vecnormalize.pkl', 'design.json', 'config.yaml', 'command.txt',
            'manifest.json')


def recover(path: str | Path) -> None:
    """Finish an interrupted swap: restore ``DIR.previous`` if ``DIR`` is missing; drop staging."""
    path = Path(path)
    prev = path.with_name(path.name + '.previous')
    staging = path.with_name(path.name + '.staging')
    if not path.exists() and prev.exists():
        prev.rename(path)
    if prev.exists():
        shutil.rmtree(prev)
    if staging.exists():
        for name in CARRIED:
            sub = staging / name
            if sub.exists() and path.exists() and not (path / name).exists():
                sub.rename(path / name)
        shutil.rmtree(staging)


def write_atomic(path: str | Path, writer: Callable[[Path], None]) -> None:
    """Build a checkpoint with ``writer(staging_dir)`` and swap it into ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    recover(path)
    staging = path.with_name(path.name + '.staging')
    staging.mkdir()
    writer(staging)
    missing = [f for f in REQUIRED if not (staging / f).is_file()]
    if missing:
        shutil.rmtree(staging)
        raise RuntimeError(f'checkpoint writer did not produce {missing}')
    prev = path.with_name(path.name + '.previous')
    if path.exists():
        for name in CARRIED:
            if (path / name).exists():
                (path / name).rename(staging / name)
        path.rename(prev)
    staging.rename(path)
    if prev.exists():
        shutil.rmtree(prev)


def is_complete(path: str | Path) -> bool:
    """Whether ``path`` holds every file of :data:`REQUIRED`."""
    path = Path(path)
    return all((path / f).is_file() for f in REQUIRED)


@dataclass
class LoadedPolicy(CheckpointDesign):
    """A checkpoint ready for deterministic inference (no environment needed).

    ``act(obs)`` takes the raw observation (obs_size,) or (B, obs_size) and returns the
    action in [-1, 1]^3 (scale by the task's ``action_max_mm`` for millimetres).
    """

    path: Path
    model: object
    vecnorm: object
    design: dict
    config: dict

    @property
    def obs_size(self) -> int:
        """Observation length the policy expects."""
        return int(self.design['obs_size'])

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Deterministic action(s) in [-1, 1]^3 for raw observations (obs_size,) / (B, obs_size).

        Raises:
            ValueError: wrong length, NaN or infinity in the observation.
        """
        obs, single = self.checked_observation(obs)
        o = self.vecnorm.normalize_obs(obs[None] if single else obs)
        a, _ = self.model.predict(o, deterministic=True)
        a = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)
        return a[0] if single else a


def load_policy(path: str | Path, n_modules: int | None = None) -> LoadedPolicy:
    """Load a checkpoint directory. With ``n_modules`` given, refuse a checkpoint for another arm.

    Raises:
        FileNotFoundError: no such directory.
        ValueError: incomplete checkpoint, another arm, or inconsistent observation size.
    """
    # lazy: torch / SB3 are heavy and only needed once a checkpoint is loaded
    import torch  # noqa: PLC0415
    import yaml  # noqa: PLC0415
    from stable_baselines3 import PPO  # noqa: PLC0415

    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(f'checkpoint directory {path} does not exist')
    if not is_complete(path):
        missing = [f for f in REQUIRED if not (path / f).is_file()]
        raise ValueError(f'checkpoint {path} is incomplete: missing {missing}')
    design = read_design_json(path)
    if n_modules is not None and int(design['n_modules']) != int(n_modules):
        raise ValueError(f'checkpoint {path} was trained for a {design["n_modules"]}-module arm, '
                         f'this arm has {n_modules} modules')
    torch.set_num_threads(1)
    model = PPO.load(str(path / 'policy.zip'), device='cpu')
    with open(path / 'vecnormalize.pkl', 'rb') as f:
        vecnorm = pickle.load(f)
    vecnorm.training = False
    exp = model.observation_space.shape[0]
    if exp != int(design['obs_size']):
        raise ValueError(f'checkpoint {path}: policy expects {exp} observations, design.json '
                         f'says {design["obs_size"]}')
    config = yaml.safe_load((path / 'config.yaml').read_text())
    return LoadedPolicy(path=path, model=model, vecnorm=vecnorm, design=design, config=config)
