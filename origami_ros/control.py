"""ROS-free logic of the policy controller (``policy_node``), unit-tested without ROS.

The node is thin glue around :class:`PolicyController`: it feeds it the latest inputs (from
``/joint_states``, ``/vsj_stiffness``, ``/tip_pose``, ``/collision``, ``/stiffness_ready``) with
their receive times and publishes whatever :meth:`PolicyController.tick` decides.

Units: everything here is in the model's units (mm, rad, model stiffness); the node converts at
the ROS boundary (m).

One policy step mirrors one step of the training/evaluation environment
(:class:`origami_ros.envs.core.ReachCore`): the observation is built from the controller's own
*commanded* displacements ``D`` (starting at 0, the straight arm), the measured stiffness, the
chords ``b = b_ini cos(gamma / 2)`` of the measured fold angles, the goal and the measured tip;
the action ``a`` in ``[-1, 1]^3`` changes the command by ``a * action_max_mm``, which is then
clamped to the step limit and to ``[0, d_max]``.

Decisions of :meth:`PolicyController.tick` (:class:`Decision.kind`):

``wait_ready``  ``/stiffness_ready`` is not (yet, or no longer) true: command nothing.
``hold``        an input is missing or older than ``input_timeout``: repeat the last command
                (if any) and do not step.
``wait_state``  the arm has not reported ``wait_updates`` fresh states since the last command yet
                (the simulator solves once per tick; stepping on an older state would break the
                one-to-one correspondence with the offline episode): command nothing this tick.
``command``     a policy step: publish ``command_mm``.
``done``        the episode is over (``max_steps`` steps, or a collision with
                ``stop_on_collision``): command nothing more.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

__all__ = ['chords_from_angles', 'parse_joint_states', 'clamp_command', 'InputTracker',
           'Decision', 'PolicyController', 'read_checkpoint_design', 'check_checkpoint_arm',
           'load_design_stiffness']

_VSJ = re.compile(r'^vsj_(\d+)_([123])$')


# ------------------------------------------------------------------------------------------
# message contents -> model quantities
# ------------------------------------------------------------------------------------------

def chords_from_angles(gamma, b_ini: float) -> np.ndarray:
    """Chords ``b = b_ini cos(gamma / 2)`` (mm) of fold angles ``gamma`` (rad), same shape."""
    return float(b_ini) * np.cos(0.5 * np.asarray(gamma, dtype=np.float64))


def parse_joint_states(names: Sequence[str], positions: Sequence[float],
                       n_modules: int) -> Tuple[np.ndarray, np.ndarray]:
    """``(tendon displacements (3,) as given, fold angles (N, 3) rad)`` from a JointState's
    ``name`` / ``position``, matched by name (``tendon_1..3``, ``vsj_<module>_<face>``), so the
    order in the message does not matter. Raises ``ValueError`` saying what is wrong (missing
    joint, length mismatch, NaN/infinity, fold angle outside [0, pi])."""
    names = list(names)
    pos = np.asarray(list(positions), dtype=np.float64)
    if len(names) != pos.size:
        raise ValueError(f'{len(names)} names but {pos.size} positions')
    idx = {nm: i for i, nm in enumerate(names)}
    tendons = np.empty(3)
    for k in range(3):
        i = idx.get(f'tendon_{k + 1}')
        if i is None:
            raise ValueError(f'no joint tendon_{k + 1}')
        tendons[k] = pos[i]
    gamma = np.empty((n_modules, 3))
    missing = []
    for j in range(n_modules):
        for k in range(3):
            i = idx.get(f'vsj_{j + 1}_{k + 1}')
            if i is None:
                missing.append(f'vsj_{j + 1}_{k + 1}')
                continue
            gamma[j, k] = pos[i]
    if missing:
        more = [nm for nm in names if _VSJ.match(nm)]
        extra = f' (the message has {len(more)} VSJs: another arm?)' if more else ''
        raise ValueError(f'missing joint(s) {", ".join(missing[:4])}'
                         f'{", ..." if len(missing) > 4 else ""}{extra}')
    if not (np.isfinite(tendons).all() and np.isfinite(gamma).all()):
        raise ValueError('NaN or infinity in positions')
    if np.any(gamma < -1e-9) or np.any(gamma > math.pi + 1e-9):
        raise ValueError('fold angle outside [0, pi] rad')
    return tendons, np.clip(gamma, 0.0, math.pi)


def clamp_command(d_new, d_prev, step_limit: float, d_max: float) -> Tuple[np.ndarray, str]:
    """Clamp a new command to ``d_prev +- step_limit`` and to ``[0, d_max]`` (same units).

    Returns ``(clamped, what)`` where ``what`` is ``''`` (nothing clamped), or names what bit:
    ``'step'`` (the step limit) and/or ``'range'`` (the displacement range), comma separated.
    NaN entries fall back to ``d_prev`` (``'nan'``)."""
    d_new = np.asarray(d_new, dtype=np.float64).reshape(3)
    d_prev = np.asarray(d_prev, dtype=np.float64).reshape(3)
    what = []
    finite = np.isfinite(d_new)
    if not finite.all():
        what.append('nan')
    d = np.where(finite, d_new, d_prev)
    s = np.clip(d, d_prev - step_limit, d_prev + step_limit)
    if np.any(np.abs(s - d) > 1e-12):
        what.append('step')
    out = np.clip(s, 0.0, d_max)
    if np.any(np.abs(out - s) > 1e-12):
        what.append('range')
    return out, ','.join(what)


# ------------------------------------------------------------------------------------------
# input bookkeeping
# ------------------------------------------------------------------------------------------

class InputTracker:
    """Latest value, receive time and update count of each named input."""

    def __init__(self, names: Sequence[str]):
        self.names = list(names)
        self.values: Dict[str, object] = {}
        self.times: Dict[str, float] = {}
        self.counts: Dict[str, int] = {n: 0 for n in self.names}

    def update(self, name: str, value, t: float) -> None:
        self.values[name] = value
        self.times[name] = float(t)
        self.counts[name] = self.counts.get(name, 0) + 1

    def get(self, name: str):
        return self.values.get(name)

    def age(self, name: str, now: float) -> float:
        t = self.times.get(name)
        return math.inf if t is None else now - t

    def stale(self, now: float, timeout: float, names: Optional[Sequence[str]] = None) -> List[str]:
        """Descriptions of the inputs (of ``names``, default all) that are missing or older than
        ``timeout`` s; empty when all are fresh."""
        out = []
        for n in (self.names if names is None else names):
            a = self.age(n, now)
            if math.isinf(a):
                out.append(f'{n} never received')
            elif a > timeout:
                out.append(f'{n} is {a:.2f} s old')
        return out

    def snapshot(self) -> Dict[str, int]:
        return dict(self.counts)

    def updates_since(self, snap: Dict[str, int], names: Sequence[str]) -> int:
        """Smallest number of updates of ``names`` since ``snap``."""
        return min(self.counts.get(n, 0) - snap.get(n, 0) for n in names)


# ------------------------------------------------------------------------------------------
# controller
# ------------------------------------------------------------------------------------------

@dataclass
class Decision:
    kind: str                                 # wait_ready | hold | wait_state | command | done
    command_mm: Optional[np.ndarray] = None   # what to publish (None: publish nothing)
    reason: str = ''
    clamped: str = ''                         # what clamp_command clamped ('' nothing)


@dataclass
class PolicyController:
    """One episode of the policy on the arm (see the module docstring).

    :param act: ``act(obs) -> action (3,)`` in ``[-1, 1]`` (``LoadedPolicy.act``).
    :param build_obs: ``build_obs(d_cmd_mm, stiffness, chords (N,3) mm, goal_mm, tip_mm)``
        (``origami_ros.envs.tasks.build_observation``).
    """

    act: Callable[[np.ndarray], np.ndarray]
    build_obs: Callable[..., np.ndarray]
    n_modules: int
    goal_mm: np.ndarray
    b_ini: float
    action_max_mm: float = 5.0
    step_limit_mm: float = 5.0
    d_max_mm: float = 170.0
    max_steps: int = 100
    input_timeout: float = 0.5
    wait_updates: int = 2
    stop_on_collision: bool = True
    d_cmd: np.ndarray = field(default_factory=lambda: np.zeros(3))
    steps: int = 0
    done: bool = False
    done_reason: str = ''
    last_command: Optional[np.ndarray] = None
    last_action: Optional[np.ndarray] = None
    last_obs: Optional[np.ndarray] = None

    STATE = ('joint_states', 'vsj_stiffness', 'tip_pose')

    def __post_init__(self):
        self.goal_mm = np.asarray(self.goal_mm, dtype=np.float64).reshape(3)
        self.inputs = InputTracker(self.STATE)
        self._snap: Optional[Dict[str, int]] = None
        self.collision = False

    # inputs ------------------------------------------------------------------------------
    def set_joint_states(self, fold_angles: np.ndarray, t: float) -> None:
        self.inputs.update('joint_states', np.asarray(fold_angles, float).reshape(self.n_modules, 3), t)

    def set_stiffness(self, s: np.ndarray, t: float) -> None:
        self.inputs.update('vsj_stiffness', np.asarray(s, float).reshape(3 * self.n_modules), t)

    def set_tip(self, tip_mm: np.ndarray, t: float) -> None:
        self.inputs.update('tip_pose', np.asarray(tip_mm, float).reshape(3), t)

    def set_collision(self, value: bool, t: float) -> None:
        # only a collision reported by a state after our last command counts (as in the
        # environment, where the collision is that of the equilibrium just reached)
        if self._snap is None or self.inputs.updates_since(self._snap, ('tip_pose',)) >= 1:
            self.collision = bool(value)

    def set_goal(self, goal_mm) -> None:
        g = np.asarray(goal_mm, dtype=np.float64).reshape(3)
        if not np.isfinite(g).all():
            raise ValueError('goal must be finite')
        self.goal_mm = g

    def reset(self) -> None:
        """A new episode from D = 0 (the caller resets the arm)."""
        self.d_cmd = np.zeros(3)
        self.steps = 0
        self.done = False
        self.done_reason = ''
        self.last_command = None
        self.last_action = None
        self.collision = False
        self._snap = None

    # the step ----------------------------------------------------------------------------
    def observation(self) -> np.ndarray:
        chords = chords_from_angles(self.inputs.get('joint_states'), self.b_ini)
        return self.build_obs(self.d_cmd, self.inputs.get('vsj_stiffness'), chords,
                              self.goal_mm, self.inputs.get('tip_pose'))

    def distance_mm(self) -> Optional[float]:
        tip = self.inputs.get('tip_pose')
        return None if tip is None else float(np.linalg.norm(np.asarray(tip) - self.goal_mm))

    def _finish(self, reason: str) -> None:
        self.done = True
        self.done_reason = reason

    def tick(self, now: float, ready: bool) -> Decision:
        if self.done:
            return Decision('done', reason=self.done_reason)
        if not ready:
            return Decision('wait_ready', reason='/stiffness_ready is not true')
        stale = self.inputs.stale(now, self.input_timeout)
        if stale:
            return Decision('hold', None if self.last_command is None else self.last_command.copy(),
                            reason='; '.join(stale))
        if self._snap is not None and self.wait_updates > 0:
            got = self.inputs.updates_since(self._snap, ('joint_states', 'tip_pose'))
            if got < self.wait_updates:
                return Decision('wait_state', reason=f'{got}/{self.wait_updates} fresh states '
                                                     f'since the last command')
        if self.stop_on_collision and self.collision and self.steps > 0:
            self._finish('collision')
            return Decision('done', reason='collision')
        obs = self.observation()
        a = np.clip(np.asarray(self.act(obs), dtype=np.float64).reshape(3), -1.0, 1.0)
        if not np.isfinite(a).all():
            return Decision('hold', None if self.last_command is None else self.last_command.copy(),
                            reason='policy returned NaN')
        want = self.d_cmd + self.action_max_mm * a
        cmd, clamped = clamp_command(want, self.d_cmd, self.step_limit_mm, self.d_max_mm)
        self.last_obs, self.last_action = obs, a
        self.d_cmd = cmd
        self.last_command = cmd.copy()
        self.steps += 1
        self._snap = self.inputs.snapshot()
        if self.max_steps > 0 and self.steps >= self.max_steps:
            self._finish('max_steps')
        return Decision('command', cmd.copy(), clamped=clamped,
                        reason=f'step {self.steps}')


# ------------------------------------------------------------------------------------------
# checkpoint metadata (cheap: no torch import)
# ------------------------------------------------------------------------------------------

def read_design_json(path) -> dict:
    """A checkpoint's ``design.json``; ``path`` is the file or its checkpoint directory.

    Raises ``OSError`` (missing) or ``ValueError`` (not a JSON object) with a clear text.
    """
    p = Path(path).expanduser()
    f = p / 'design.json' if p.is_dir() else p
    if not f.is_file():
        if not p.exists():
            raise OSError(f'checkpoint directory {p} does not exist')
        raise OSError(f'checkpoint {p} has no design.json (not a checkpoint directory?)')
    try:
        d = json.loads(f.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f'{f}: design.json is not valid JSON: {e}') from None
    if not isinstance(d, dict):
        raise ValueError(f'{f}: design.json is not a JSON object')
    return d


def load_design_stiffness(path) -> np.ndarray:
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


def read_checkpoint_design(path) -> dict:
    """``design.json`` of a checkpoint directory (``OSError``/``ValueError`` with a clear text)."""
    p = Path(path).expanduser()
    if not p.is_dir():
        raise OSError(f'checkpoint directory {p} does not exist')
    d = read_design_json(p)
    for k in ('n_modules', 'obs_size', 'task', 'stiffness'):
        if k not in d:
            raise ValueError(f"checkpoint {p}: design.json has no '{k}'")
    return d


def check_checkpoint_arm(design: dict, n_modules: int, obs_size: int, path='') -> None:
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
