"""The deployed policy without torch: SB3's deterministic action in numpy (``docs/deployment.md``).

``origami-train`` writes ``policy_numpy.npz`` into every checkpoint beside ``policy.zip``
(:func:`export_checkpoint`; ``python tools/export_policy.py`` does it for existing checkpoints).
It holds what the deterministic action needs and nothing else:

* the observation normalisation of ``vecnormalize.pkl`` (``obs_mean``, ``obs_var``,
  ``epsilon``, ``clip_obs``, ``norm_obs``), applied as SB3's ``VecNormalize.normalize_obs``
  does (float64, clipped, then float32);
* the actor's layers (``W0, b0, W1, b1, ...``: ``mlp_extractor.policy_net`` then
  ``action_net``, float32) and the activation between them (``ReLU`` / ``Tanh`` / ``ELU`` /
  ``LeakyReLU`` / ``SiLU``), evaluated in float32 as torch does; the action is the
  Gaussian's mean (``deterministic=True``), clipped
  to the action space ``[low, high]`` as ``PPO.predict`` does;
* ``source_sha256``: the hash of ``policy.zip`` and ``vecnormalize.pkl`` it was exported from;
  a file that does not match them is stale and not used (:func:`load_inference_policy` then
  loads SB3, with a warning naming the fix).

:class:`NumpyPolicy` needs numpy only, so ``policy_node`` starts without importing torch.
``test/unit/test_policy_export.py`` checks it equals SB3's deterministic action to 1e-6 on 1,000
observations of the training distribution for the shipped checkpoints, and (in float64, against
torch's modules in double precision) that it computes the same function to 1e-9; in float32 the
two differ by rounding alone, as much as SB3 differs from itself between a batch and a single
observation (``docs/deployment.md``).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from origami_ros.control.design_file import CheckpointDesign, read_design_json

if TYPE_CHECKING:
    from collections.abc import Callable

    from numpy.typing import ArrayLike
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

__all__ = ['EXPORT_NAME', 'NumpyPolicy', 'export_checkpoint', 'export_policy',
           'load_inference_policy', 'source_hash']

EXPORT_NAME = 'policy_numpy.npz'
FORMAT = 1
_ACT = {
    'ReLU': lambda x: np.maximum(x, 0.0),
    'Tanh': np.tanh,
    'ELU': lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
    'LeakyReLU': lambda x: np.where(x > 0, x, 0.01 * x),
    'SiLU': lambda x: x / (1.0 + np.exp(-x)),
}


def source_hash(checkpoint: str | Path) -> str:
    """sha256 of the checkpoint's ``policy.zip`` and ``vecnormalize.pkl`` (in that order)."""
    h = hashlib.sha256()
    for name in ('policy.zip', 'vecnormalize.pkl'):
        h.update((Path(checkpoint) / name).read_bytes())
    return h.hexdigest()


@dataclass
class NumpyPolicy(CheckpointDesign):
    """The deterministic actor of a checkpoint (module docstring); ``act`` as ``LoadedPolicy``.

    Attributes:
        layers: ``[(W (out, in) float32, b (out,) float32), ...]``, the last one the action.
        activation: name of the hidden activation.
        obs_mean, obs_var: (obs,) float64 normalisation statistics.
        epsilon, clip_obs: VecNormalize's constants.
        norm_obs: whether observations are normalised.
        low, high: (3,) action bounds.
        design: the checkpoint's ``design.json`` (when loaded from a checkpoint), else {}.
        path: the checkpoint directory, or None.
    """

    layers: list
    activation: str
    obs_mean: np.ndarray
    obs_var: np.ndarray
    epsilon: float
    clip_obs: float
    norm_obs: bool
    low: np.ndarray
    high: np.ndarray
    design: dict = field(default_factory=dict)
    path: Path | None = None

    dtype: type = np.float32

    def __post_init__(self) -> None:
        self._layers = {t: [(np.asarray(W, t), np.asarray(b, t)) for W, b in self.layers]
                        for t in (np.float32, np.float64)}

    @property
    def obs_size(self) -> int:
        """Observation length the policy expects."""
        return int(self.layers[0][0].shape[1])

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """SB3's ``VecNormalize.normalize_obs`` (float64 arithmetic, float32 result)."""
        if not self.norm_obs:
            return np.asarray(obs, dtype=np.float32)
        o = np.clip((obs - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon),
                    -self.clip_obs, self.clip_obs)
        return o.astype(np.float32)

    def act(self, obs: ArrayLike) -> np.ndarray:
        """Deterministic action(s) in [-1, 1]^3 for raw observations (obs_size,) / (B, obs_size).

        Raises:
            ValueError: wrong length, NaN or infinity in the observation.
        """
        obs, single = self.checked_observation(obs)
        # float32 like SB3's torch forward pass (dtype float64: the same sums without rounding)
        dt = self.dtype
        x = self.normalize(obs[None] if single else obs).astype(dt)
        f = _ACT[self.activation]
        for i, (W, b) in enumerate(self._layers[dt]):
            x = (x @ W.T + b).astype(dt)
            if i < len(self.layers) - 1:
                x = f(x).astype(dt)
        a = np.clip(x, self.low, self.high)
        a = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0)
        return a[0] if single else a

    @classmethod
    def load(cls, path: str | Path, design: dict | None = None) -> NumpyPolicy:
        """Read a ``policy_numpy.npz``; ``ValueError`` when it is not one."""
        with np.load(path, allow_pickle=False) as z:
            if int(z.get('format', -1)) != FORMAT:
                raise ValueError(f'{path}: not a policy export of format {FORMAT}')
            n = int(z['n_layers'])
            layers = [(z[f'W{i}'].astype(np.float32), z[f'b{i}'].astype(np.float32))
                      for i in range(n)]
            act = str(z['activation'])
            if act not in _ACT:
                raise ValueError(f'{path}: unsupported activation {act!r}')
            return cls(layers=layers, activation=act,
                       obs_mean=z['obs_mean'].astype(np.float64),
                       obs_var=z['obs_var'].astype(np.float64), epsilon=float(z['epsilon']),
                       clip_obs=float(z['clip_obs']), norm_obs=bool(z['norm_obs']),
                       low=z['low'].astype(np.float32), high=z['high'].astype(np.float32),
                       design=design or {})


def export_policy(model: PPO, vecnorm: VecNormalize, path: str | Path,
                  source_sha256: str = '') -> Path:
    """Write the deterministic actor of an SB3 ``PPO`` and its ``VecNormalize`` (needs torch).

    Raises:
        ValueError: a policy this export cannot represent (squashed output / gSDE, an image
            or dict observation, an unsupported activation).
    """
    import torch  # noqa: PLC0415 - training side only

    pol = model.policy
    if getattr(pol, 'squash_output', False) or getattr(pol, 'use_sde', False):
        raise ValueError('export: squashed (gSDE) policies are not supported')
    if type(pol.features_extractor).__name__ != 'FlattenExtractor':
        raise ValueError(f'export: features extractor {type(pol.features_extractor).__name__} '
                         f'is not supported (FlattenExtractor only)')
    layers, acts = [], set()
    for m in list(pol.mlp_extractor.policy_net) + [pol.action_net]:
        if isinstance(m, torch.nn.Linear):
            layers.append((m.weight.detach().cpu().numpy().astype(np.float32),
                           m.bias.detach().cpu().numpy().astype(np.float32)))
        else:
            acts.add(type(m).__name__)
    if len(acts) > 1 or (acts and next(iter(acts)) not in _ACT):
        raise ValueError(f'export: activation(s) {sorted(acts)} not supported')
    act = next(iter(acts)) if acts else 'ReLU'
    rms = vecnorm.obs_rms
    space = model.action_space
    arrays = {'format': np.array(FORMAT), 'n_layers': np.array(len(layers)),
              'activation': np.array(act), 'obs_mean': np.asarray(rms.mean, np.float64),
              'obs_var': np.asarray(rms.var, np.float64), 'epsilon': np.array(vecnorm.epsilon),
              'clip_obs': np.array(vecnorm.clip_obs), 'norm_obs': np.array(bool(vecnorm.norm_obs)),
              'low': np.asarray(space.low, np.float32), 'high': np.asarray(space.high, np.float32),
              'source_sha256': np.array(source_sha256)}
    for i, (W, b) in enumerate(layers):
        arrays[f'W{i}'], arrays[f'b{i}'] = W, b
    path = Path(path)
    tmp = path.with_name(path.name + '.partial.npz')
    np.savez(tmp, **arrays)
    tmp.replace(path)
    return path


def export_checkpoint(checkpoint: str | Path) -> Path:
    """Export a checkpoint directory's policy into ``<checkpoint>/policy_numpy.npz`` (torch)."""
    from origami_ros.coopt.checkpoint import load_policy  # noqa: PLC0415

    ck = Path(checkpoint)
    loaded = load_policy(ck)
    return export_policy(loaded.model, loaded.vecnorm, ck / EXPORT_NAME, source_hash(ck))


def load_inference_policy(checkpoint: str | Path, n_modules: int | None = None,
                          warn: Callable[[str], object] | None = None) -> tuple[Any, str]:
    """The checkpoint's policy for inference: the numpy export when it is there and current.

    Args:
        checkpoint: the checkpoint directory.
        n_modules: refuse a checkpoint for another arm (as ``load_policy``).
        warn: ``warn(text)`` when the export is missing or stale and SB3 (torch) is loaded
            instead (default: no message).

    Returns:
        ``(policy, kind)``: a :class:`NumpyPolicy` and ``'numpy'``, or a ``LoadedPolicy`` and
        ``'sb3'``.

    Raises:
        FileNotFoundError, ValueError: as ``load_policy``.
    """
    ck = Path(checkpoint)
    if not ck.is_dir():
        raise FileNotFoundError(f'checkpoint directory {ck} does not exist')
    exp = ck / EXPORT_NAME
    why = f'{exp} is missing'
    if exp.is_file():
        design = read_design_json(ck)
        if n_modules is not None and int(design['n_modules']) != int(n_modules):
            raise ValueError(f'checkpoint {ck} was trained for a {design["n_modules"]}-module '
                             f'arm, this arm has {n_modules} modules')
        with np.load(exp, allow_pickle=False) as z:
            stored = str(z['source_sha256']) if 'source_sha256' in z else ''
        if stored and stored == source_hash(ck):
            pol = NumpyPolicy.load(exp, design)
            pol.path = ck
            if pol.obs_size != int(design['obs_size']):
                raise ValueError(f'checkpoint {ck}: {EXPORT_NAME} expects {pol.obs_size} '
                                 f'observations, design.json says {design["obs_size"]}')
            return pol, 'numpy'
        why = f'{exp} is stale (exported from another policy.zip / vecnormalize.pkl)'
    if warn is not None:
        warn(f'{why}: loading the SB3 policy with torch instead (slower start); run '
             f'python tools/export_policy.py {ck}')
    from origami_ros.coopt.checkpoint import load_policy  # noqa: PLC0415 - torch
    return load_policy(ck, n_modules=n_modules), 'sb3'
