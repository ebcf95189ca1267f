"""Excitation plans: heater levels and tendon sequences that identify the arm file.

A plan is a list of episodes, each: heater setpoints (3N, °C), how long to wait for the joints to
reach them (``heat_s``), and a sequence of tendon commands (mm, motor frame), each held
``dwell_s`` and measured over its last ``window_s``. Consecutive commands differ by at most
``step_mm`` on every tendon (``sim_node``'s ``max_command_step``, a motor's step limit), and
every episode starts and ends released.

:func:`make_plan` builds the default plan for an arm (why each episode is there):

* ``cold`` -- every joint at ambient: rigid, so every pull stalls and the tension reads the
  force limit itself;
* ``module_j`` (j = 1..N) -- module j hot (``hot_c``), the others cold: only module j bends,
  so its three joints are seen apart from the rest (each tendon, then pairs);
* ``all_hot`` and ``all_<T>`` at intermediate temperatures -- every joint on the rubbery
  plateau and on the transition: the curve's ``s_soft``, ``s_rigid`` (through the transition)
  and ``t_glass``, and the share of each joint along a face;
* ``heldout_*`` -- other temperatures (a seeded per-joint mix) and two-tendon commands, never
  fitted: the held-out check.

Each sweep's amplitude is cut where, on the plan's arm (the arm file given, usually the
nominal), the tension would pass ``0.85 F_l`` (stalls are planned only in ``cold`` and on the
transition), a chord would come within 3 mm of ``b_min``, the tip would go below
``min_tip_z_mm`` or the arm would come within ``clearance_mm`` of the task's obstacles. The
heating wait is the time the first-order lag needs to come within ``settle_c`` of every new
setpoint (``tau ln(|dT| / settle_c)``).
:func:`origami_ros.calibration.fit.plan_identifiability` is the proof that the plan identifies
what it claims.
"""
from __future__ import annotations

import math
import os
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import yaml

from origami_ros.locate import read_yaml_file

from .arm_file import ArmFile

if TYPE_CHECKING:
    from origami_ros.model.forward import ForwardModel

__all__ = ['Plan', 'PlanEpisode', 'make_plan', 'load_plan', 'MAX_PLAN_S']

#: A plan must fit in this much real-arm time, heating included (issue 21).
MAX_PLAN_S = 15 * 60.0


@dataclass
class PlanEpisode:
    """One heater level and its tendon sequence."""

    name: str
    setpoints: list[float]
    heat_s: float
    commands: list[list[float]]
    heldout: bool = False


@dataclass
class Plan:
    """An excitation plan (module docstring). Times in s of real-arm time, commands in mm."""

    name: str
    n_modules: int
    arm: str
    episodes: list[PlanEpisode]
    dwell_s: float = 0.4
    window_s: float = 0.3
    sample_hz: float = 50.0
    step_mm: float = 5.0
    d_max_mm: float = 170.0
    setpoint_range: tuple[float, float] = (20.0, 90.0)
    identifiability: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.check()

    @property
    def duration_s(self) -> float:
        """Real-arm time: every heating wait plus every command's dwell."""
        return sum(e.heat_s + len(e.commands) * self.dwell_s for e in self.episodes)

    @property
    def n_windows(self) -> int:
        """Measurement windows (commands) in the plan."""
        return sum(len(e.commands) for e in self.episodes)

    def check(self) -> None:
        """Raise ``ValueError`` naming what is wrong (limits, steps, lengths, timing)."""
        if not self.episodes:
            raise ValueError(f'plan {self.name!r} has no episodes')
        if not 0 < self.window_s <= self.dwell_s:
            raise ValueError(f'plan {self.name!r}: need 0 < window_s <= dwell_s, got '
                             f'{self.window_s}, {self.dwell_s}')
        n3 = 3 * self.n_modules
        lo, hi = self.setpoint_range
        for e in self.episodes:
            sp = np.asarray(e.setpoints, float)
            if sp.shape != (n3,) or not np.isfinite(sp).all():
                raise ValueError(f'plan episode {e.name!r}: setpoints must be {n3} finite '
                                 f'numbers, got {e.setpoints!r}')
            if sp.min() < lo or sp.max() > hi:
                raise ValueError(f'plan episode {e.name!r}: setpoints outside the safe heater '
                                 f'range [{lo}, {hi}] degC: {sp.round(1).tolist()}')
            if not (math.isfinite(e.heat_s) and e.heat_s >= 0):
                raise ValueError(f'plan episode {e.name!r}: heat_s must be >= 0')
            C = np.asarray(e.commands, float).reshape(-1, 3) if e.commands else np.zeros((0, 3))
            if C.size and (not np.isfinite(C).all() or C.min() < 0 or C.max() > self.d_max_mm):
                raise ValueError(f'plan episode {e.name!r}: commands outside [0, '
                                 f'{self.d_max_mm}] mm')
            path = np.vstack([np.zeros((1, 3)), C, np.zeros((1, 3))])
            jump = np.abs(np.diff(path, axis=0)).max(initial=0.0)
            if jump > self.step_mm + 1e-9:
                raise ValueError(f'plan episode {e.name!r}: a command step of {jump:g} mm '
                                 f'exceeds step_mm = {self.step_mm:g} (it must start and end '
                                 f'released)')

    # io -------------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """Plain data (YAML)."""
        d = asdict(self)
        d['setpoint_range'] = list(self.setpoint_range)
        d['duration_s'] = round(self.duration_s, 1)
        return d

    def save(self, path: str | os.PathLike) -> Path:
        """Write the plan atomically."""
        path = Path(path).expanduser()
        path.parent.mkdir(parents=True, exist_ok=True)
        text = '# excitation plan (origami-calibrate plan); docs/calibration.md\n' + \
            yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None, width=100)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + '.', suffix='.tmp')
        try:
            with os.fdopen(fd, 'w') as f:
                f.write(text)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def from_dict(cls, d: dict, source: str = 'plan') -> Plan:
        """From :meth:`to_dict`'s data."""
        if not isinstance(d, dict) or 'episodes' not in d:
            raise ValueError(f'{source}: not an excitation plan (no episodes)')
        d = dict(d)
        d.pop('duration_s', None)
        known = {'name', 'n_modules', 'arm', 'episodes', 'dwell_s', 'window_s', 'sample_hz',
                 'step_mm', 'd_max_mm', 'setpoint_range', 'identifiability'}
        bad = set(d) - known
        if bad:
            raise ValueError(f'{source}: unknown keys {sorted(bad)}')
        try:
            eps = [PlanEpisode(**e) for e in d.pop('episodes')]
            d['setpoint_range'] = tuple(d.get('setpoint_range', (20.0, 90.0)))
            return cls(episodes=eps, **d)
        except TypeError as e:
            raise ValueError(f'{source}: {e}') from e

    def subset(self, episodes: int) -> Plan:
        """The first ``episodes`` episodes plus the first held-out one (a short plan)."""
        fit = [e for e in self.episodes if not e.heldout][:episodes]
        held = [e for e in self.episodes if e.heldout][:1]
        return Plan(**{**self.__dict__, 'name': f'{self.name}-short{episodes}',
                       'episodes': fit + held, 'identifiability': {}})


def load_plan(path: str | os.PathLike) -> Plan:
    """Read a plan file (``ValueError`` naming the problem, ``FileNotFoundError``)."""
    d = read_yaml_file(path, 'plan file')
    return Plan.from_dict(d, source=f'plan file {Path(path).expanduser()}')


def _sweep(targets: np.ndarray, step: float) -> list[np.ndarray]:
    """Commands from 0 through each target (in ``step`` increments) and back to 0."""
    out: list[np.ndarray] = []
    cur = np.zeros(3)
    for tgt in list(targets) + [np.zeros(3)]:
        tgt = np.asarray(tgt, float)
        n = int(np.ceil(np.abs(tgt - cur).max() / step - 1e-9))
        for i in range(1, n + 1):
            out.append(cur + (tgt - cur) * i / n)
        cur = tgt
    return out


def _limit(arm: ArmFile, fm: ForwardModel, S: np.ndarray, direction: np.ndarray, amp: float,
           step: float, obstacles: np.ndarray | None, min_tip_z: float, clearance: float,
           allow_stall: bool) -> float:
    """Largest amplitude <= amp (multiple of step) safe along ``direction`` on the plan arm."""
    from origami_ros.envs.collision import in_collision  # noqa: PLC0415

    p = fm.params
    eq = None
    ok_amp = 0.0
    n = int(amp // step)
    for i in range(1, n + 1):
        D = np.clip(direction * step * i + np.asarray(arm.tendon_offset_mm), 0, p.d_max)
        eq = fm.solve(D, S, start=eq)
        if not bool(eq.converged):
            break
        if not allow_stall and np.max(eq.tendon_tension) > 0.85 * p.force_limit:
            break
        if np.min(eq.chords) < p.b_min + 3.0 or eq.tip_position[2] < min_tip_z:
            break
        if obstacles is not None and len(obstacles) and bool(
                in_collision(eq.plate_poses[None], obstacles, clearance=clearance)[0]):
            break
        ok_amp = step * i
    return ok_amp


def _levels(n: int, cold: float, hot_c: float, warm_c: tuple[float, ...],
            seed: int) -> list[tuple[str, np.ndarray, list[np.ndarray], bool, bool]]:
    """The plan's heater levels: ``(label, setpoints, directions, stall allowed, held out)``."""
    n3 = 3 * n
    eye = np.eye(3)
    singles = [eye[k] for k in range(3)]
    pairs = [np.array([1.0, 1.0, 0.0]), np.array([0.0, 1.0, 1.0]), np.array([1.0, 0.0, 1.0])]
    levels: list[tuple[str, np.ndarray, list[np.ndarray], bool, bool]] = []
    levels.append(('cold', np.full(n3, cold), singles, True, False))
    for j in range(n):
        sp = np.full(n3, cold)
        sp[3 * j:3 * j + 3] = hot_c
        levels.append((f'module_{j + 1}', sp, singles + pairs[:1], False, False))
    levels.append(('all_hot', np.full(n3, hot_c), singles + pairs, False, False))
    for w in warm_c:   # on the transition the pull stalls early: stalls allowed, short sweeps
        levels.append((f'all_{w:g}C', np.full(n3, w), singles + pairs[1:2], True, False))
    rng = np.random.default_rng(seed)
    mix = rng.uniform(min(warm_c), hot_c, n3).round(1)
    levels.append(('heldout_mix', mix, pairs, False, True))
    levels.append(('heldout_64C', np.full(n3, 64.0), [np.array([1.0, 0.5, 0.0]),
                                                      np.array([0.0, 0.6, 1.0])], False, True))
    return levels


def make_plan(arm: ArmFile, name: str = 'excitation', hot_c: float = 80.0,
              warm_c: tuple[float, ...] = (62.0, 64.0, 66.0, 68.0), amplitude_mm: float = 45.0,
              settle_c: float = 0.25, dwell_s: float = 0.4, window_s: float = 0.3,
              step_mm: float = 5.0, task: str = '', min_tip_z_mm: float = 60.0,
              clearance_mm: float = 3.0, seed: int = 0) -> Plan:
    """The default plan for ``arm`` (module docstring).

    Args:
        arm: the arm file the plan is made on (its curve, tau, force limit): usually nominal.
        hot_c: heater level of a soft joint (rubbery plateau), °C.
        warm_c: intermediate levels (on the transition), °C.
        amplitude_mm: largest pull of a sweep before the safety cuts.
        settle_c: the heating wait lasts until every joint is this close to its setpoint.
        dwell_s: hold per command, s.
        window_s: the measured tail of each hold, s.
        step_mm: largest command change per step (the motors' / sim_node's step limit).
        task: task of ``config/tasks.yaml`` whose obstacles the plan must keep clear of.
        min_tip_z_mm: the tip stays above this height.
        clearance_mm: distance kept from the obstacles (beyond the arm's own clearance).
        seed: seed of the held-out episode's per-joint temperature mix.
        name: the plan's name.

    Raises:
        ValueError: the plan would exceed :data:`MAX_PLAN_S` or a limit.
    """
    from origami_ros.envs import collision  # noqa: PLC0415
    from origami_ros.envs.tasks import load_task  # noqa: PLC0415

    th = arm.thermal_params()
    n = arm.n_modules
    n3 = 3 * n
    fm = arm.forward_model()
    obstacles = None
    if task:
        obstacles = collision.obstacle_arrays(load_task(task, n).obstacles)
    amb = th.ambient
    lo_sp, hi_sp = th.setpoint_min, th.setpoint_max
    cold = max(amb, lo_sp)
    if not lo_sp <= hot_c <= hi_sp:
        raise ValueError(f'hot_c = {hot_c} outside the safe heater range [{lo_sp}, {hi_sp}]')
    levels = _levels(n, cold, hot_c, warm_c, seed)
    episodes = []
    T_now = np.full(n3, amb)
    for label, sp, dirs, stall, held in levels:
        gap = np.abs(sp - T_now).max()
        heat = th.tau * math.log(gap / settle_c) if gap > settle_c else 0.0
        T_now = sp.copy()
        S = np.clip(arm.stiffness(sp), fm.params.s_min, fm.params.s_max)
        targets = []
        for d in dirs:
            amp = min(10.0 if label == 'cold' else 25.0, amplitude_mm) if stall else amplitude_mm
            a = _limit(arm, fm, S, d, amp, step_mm, obstacles, min_tip_z_mm,
                       clearance_mm + fm.params.clearance, stall)
            if a >= step_mm:
                targets.append(d * a)
        cmds = []
        for tgt in targets:
            cmds += _sweep([tgt], step_mm)
        if not cmds:
            continue
        episodes.append(PlanEpisode(label, [float(x) for x in sp], math.ceil(heat * 100) / 100,
                                    [[round(float(x), 4) for x in c] for c in cmds], held))
    plan = Plan(name=name, n_modules=n, arm=arm.name, episodes=episodes, dwell_s=dwell_s,
                window_s=window_s, step_mm=step_mm, d_max_mm=float(fm.params.d_max),
                setpoint_range=(float(lo_sp), float(hi_sp)))
    if plan.duration_s > MAX_PLAN_S:
        raise ValueError(f'the plan needs {plan.duration_s / 60:.1f} min of arm time, more than '
                         f'{MAX_PLAN_S / 60:.0f} min (tau = {th.tau:g} s): fewer warm levels or '
                         f'a shorter dwell')
    return plan
