"""Recordings for calibration: what the fit reads, from MCAP files or from a synthetic arm.

A :class:`Recording` is one continuous run of an excitation plan on one arm (from a reset at
ambient): the heater setpoint history, the measured temperatures, and one *window* per held
command (the mean of the tip, tension and achieved-displacement samples in the last
``window_s`` of each command's dwell, and how many samples it averaged). Within-window scatter
is kept as pooled sums (:attr:`Recording.scatter`): the sensors' noise is estimated from it,
independent of any model, which gives the fit its weights and the held-out noise floor.

Times are seconds of *arm* time: a recording made with ``--time-scale k`` (the simulated arm's
time constant divided by k) has its times multiplied by k on reading, so the fitted ``tau`` is the
real arm's.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ['Recording', 'Scatter', 'CHANNELS']

#: Sensor channels with a noise estimate.
CHANNELS = ('tip', 'tension_rel', 'temperature', 'displacement')


@dataclass
class Scatter:
    """Pooled within-window scatter of one channel: sum of squared deviations and its dof."""

    ss: float = 0.0
    dof: int = 0

    def add(self, samples: np.ndarray, rel_to: np.ndarray | None = None) -> None:
        """Add one window's samples (n, m): deviations from their mean (relative if asked)."""
        x = np.asarray(samples, dtype=float)
        if x.shape[0] < 2:
            return
        dev = x - x.mean(axis=0)
        if rel_to is not None:
            ref = np.abs(np.asarray(rel_to, dtype=float))
            keep = ref > 1e-3
            if not keep.any():
                return
            dev = dev[:, keep] / ref[keep]
        self.ss += float(np.sum(dev ** 2))
        self.dof += (x.shape[0] - 1) * dev.shape[1]

    @property
    def sd(self) -> float | None:
        """Pooled standard deviation of one sample (None without scatter)."""
        return float(np.sqrt(self.ss / self.dof)) if self.dof > 0 else None


@dataclass
class Recording:
    """One recorded run of a plan (see the module docstring). Units: mm, °C, s, model units.

    Attributes:
        name: where it came from (file name).
        n_modules: N.
        ambient: temperature of every joint at ``setpoint_t[0]`` (the run starts after a reset).
        setpoint_t: (E,) times the heater setpoints changed; setpoint: (E, 3N) the new values.
        temp_t: (K,) times of temperature samples; temp: (K, 3N) measured temperatures.
        t: (W,) window mid times; episode: (W,) plan episode of each window; heldout: (W,).
        command: (W, 3) the motor command held (motor frame), mm.
        tip: (W, 3) mean measured tip, mm; tension: (W, 3) mean tensions; displacement: (W, 3)
            mean achieved displacement (motor frame), mm; n: (W,) samples per window.
        scatter: pooled within-window scatter per channel (:data:`CHANNELS`).
        has_tension: the recording measured tensions.
        meta: plan / arm names and anything else the file said.
    """

    name: str
    n_modules: int
    ambient: float
    setpoint_t: np.ndarray
    setpoint: np.ndarray
    temp_t: np.ndarray
    temp: np.ndarray
    t: np.ndarray
    episode: np.ndarray
    heldout: np.ndarray
    command: np.ndarray
    tip: np.ndarray
    tension: np.ndarray
    displacement: np.ndarray
    n: np.ndarray
    scatter: dict[str, Scatter] = field(default_factory=lambda: {c: Scatter() for c in CHANNELS})
    has_tension: bool = True
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n3 = 3 * self.n_modules
        W = len(self.t)
        for key, shape in (('setpoint', (len(self.setpoint_t), n3)),
                           ('temp', (len(self.temp_t), n3)),
                           ('command', (W, 3)), ('tip', (W, 3)), ('tension', (W, 3)),
                           ('displacement', (W, 3))):
            arr = np.asarray(getattr(self, key), dtype=float).reshape(shape)
            if not np.isfinite(arr).all():
                raise ValueError(f'recording {self.name}: {key} has non-finite values')
            setattr(self, key, arr)
        if W == 0:
            raise ValueError(f'recording {self.name}: no measurement windows (no held commands)')
        if len(self.setpoint_t) == 0:
            raise ValueError(f'recording {self.name}: no heater setpoints recorded')
        order = np.argsort(self.setpoint_t, kind='stable')
        self.setpoint_t = np.asarray(self.setpoint_t, float)[order]
        self.setpoint = self.setpoint[order]
        self.episode = np.asarray(self.episode, dtype=int)
        self.heldout = np.asarray(self.heldout, dtype=bool)
        self.n = np.asarray(self.n, dtype=float)

    def subset(self, keep: np.ndarray) -> Recording:
        """The same recording with only the windows ``keep`` (bool mask); temperatures kept."""
        keep = np.asarray(keep, dtype=bool)
        w = {k: getattr(self, k)[keep] for k in ('t', 'episode', 'heldout', 'command', 'tip',
                                                 'tension', 'displacement', 'n')}
        return Recording(name=self.name, n_modules=self.n_modules, ambient=self.ambient,
                         setpoint_t=self.setpoint_t, setpoint=self.setpoint,
                         temp_t=self.temp_t, temp=self.temp, scatter=self.scatter,
                         has_tension=self.has_tension, meta=self.meta, **w)

    @property
    def n_windows(self) -> int:
        """Number of measurement windows."""
        return len(self.t)

    def episodes(self) -> list[np.ndarray]:
        """Window indices of each plan episode, in time order (episodes in order of start)."""
        out: dict[int, list[int]] = {}
        for i in np.argsort(self.t, kind='stable'):
            out.setdefault(int(self.episode[i]), []).append(int(i))
        return [np.asarray(v) for _, v in sorted(out.items(), key=lambda kv: self.t[kv[1][0]])]
