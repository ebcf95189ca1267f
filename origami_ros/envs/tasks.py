"""Task definitions (goal, obstacles) and environment settings from ``config/tasks.yaml``."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from origami_ros.locate import load_config
from origami_ros.units import D_MAX_MM

from .collision import Rectangle


@dataclass(frozen=True)
class Reward:
    """Weights of the step reward ``-r_c collision + r_s success + r_d / (0.2 + d)``.

    Attributes:
        r_c: collision penalty.
        r_s: success bonus.
        r_d: weight of the distance term (``d`` the tip-goal distance, mm).
    """

    r_c: float = 10.0
    r_s: float = 1.0
    r_d: float = 1.0


@dataclass(frozen=True)
class GoalRegion:
    """Axis-aligned box of goals (mm) a task serves at run time (``goal_region`` in tasks.yaml).

    Attributes:
        lo: (3,) lower corner [x, y, z], mm.
        hi: (3,) upper corner [x, y, z], mm.
    """

    lo: np.ndarray
    hi: np.ndarray

    def sample(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Uniform goals in the box.

        Args:
            rng: random generator.
            n: number of goals.

        Returns:
            (n, 3) goals, mm.
        """
        return rng.uniform(self.lo, self.hi, size=(int(n), 3))

    def contains(self, goal: np.ndarray) -> bool:
        """Whether ``goal`` (3,) mm lies in the box (borders included)."""
        g = np.asarray(goal, dtype=np.float64)
        return bool(np.all(g >= self.lo) and np.all(g <= self.hi))


def _goal_region(cfg: dict | None, name: str) -> GoalRegion | None:
    """Parse ``goal_region: {x: [lo, hi], y: [lo, hi], z: [lo, hi]}`` (mm); None when absent."""
    if cfg is None:
        return None
    try:
        lo = np.array([float(cfg[a][0]) for a in 'xyz'])
        hi = np.array([float(cfg[a][1]) for a in 'xyz'])
    except (KeyError, IndexError, TypeError, ValueError) as e:
        raise ValueError(f'task {name!r}: goal_region must be {{x: [lo, hi], y: [lo, hi], '
                         f'z: [lo, hi]}} in mm, got {cfg!r}') from e
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
        raise ValueError(f'task {name!r}: goal_region needs finite bounds with lo <= hi, '
                         f'got {cfg!r}')
    return GoalRegion(lo=lo, hi=hi)


@dataclass(frozen=True)
class TaskSpec:
    """One reaching task and the environment settings it runs with."""

    name: str
    goal: np.ndarray
    obstacles: tuple
    n_modules: int = 5
    max_steps: int = 100
    action_max_mm: float = 5.0
    d_max_mm: float = D_MAX_MM
    success_mm: float = 3.0
    terminate_on_collision: bool = True
    reward: Reward = field(default_factory=Reward)
    goal_region: GoalRegion | None = None


def task_names() -> list[str]:
    """Names of the tasks in ``config/tasks.yaml``, in file order."""
    return list(load_config('tasks')['tasks'])


def load_task(name: str, n_modules: int | None = None, **overrides: object) -> TaskSpec:
    """The task ``name`` (reach, one_obstacle, two_obstacles) with its environment settings."""
    cfg = load_config('tasks')
    if name not in cfg['tasks']:
        raise ValueError(f'unknown task {name!r}; choose one of {sorted(cfg["tasks"])}')
    t = cfg['tasks'][name]
    env = dict(cfg.get('env', {}))
    env['reward'] = Reward(**env.get('reward', {}))
    if n_modules is not None:
        env['n_modules'] = int(n_modules)
    env.update(overrides)
    obstacles = tuple(Rectangle(*map(float, o)) for o in t.get('obstacles', []))
    region = _goal_region(t.get('goal_region'), name)
    return TaskSpec(name=name, goal=np.asarray(t['goal'], dtype=np.float64), obstacles=obstacles,
                    goal_region=region, **env)


def design(name_or_values: str | Sequence[float], n_modules: int) -> np.ndarray:
    """A fixed design: a name from config (``S1``, ``S4``, ``S1_5``...) or a sequence of values.

    ``S1``/``S4`` resolve to their ``_5`` extension for 5 modules (tasks.md, baselines).
    """
    designs = load_config('tasks')['designs']
    if isinstance(name_or_values, str):
        name = name_or_values
        extended = f'{name}_{n_modules}'
        if name in designs and len(designs[name]) != 3 * n_modules and extended in designs:
            name = extended
        if name not in designs:
            raise ValueError(f'unknown design {name_or_values!r}; known: {sorted(designs)}')
        vals = np.asarray(designs[name], dtype=np.float64)
    else:
        vals = np.asarray(name_or_values, dtype=np.float64)
    if vals.shape != (3 * n_modules,):
        raise ValueError(f'design must have {3 * n_modules} stiffnesses for {n_modules} modules, '
                         f'got {vals.shape}')
    return vals


def observation_size(n_modules: int) -> int:
    """Observation length: D (3), S (3N), B (3N), goal (3), tip (3)."""
    return 6 * n_modules + 9


def build_observation(d_cmd: np.ndarray, stiffness: np.ndarray, chords: np.ndarray,
                      goal: np.ndarray, tip: np.ndarray) -> np.ndarray:
    """Observation vector(s), float32 (..., 6N+9).

    Layout (documented extra: the tip position is appended to the paper's entries):
    commanded tendon displacements D (3, mm), stiffnesses S (3N), chords B (3N, mm, module-major),
    goal position (3, mm), tip position (3, mm). Raw units; VecNormalize standardises them.
    """
    d_cmd = np.asarray(d_cmd, dtype=np.float64)
    lead = d_cmd.shape[:-1]
    chords = np.asarray(chords, dtype=np.float64).reshape(lead + (-1,))
    goal = np.broadcast_to(np.asarray(goal, dtype=np.float64), lead + (3,))
    stiffness = np.asarray(stiffness, dtype=np.float64).reshape(lead + (-1,))
    return np.concatenate([d_cmd, stiffness, chords, goal, np.asarray(tip, dtype=np.float64)],
                          axis=-1).astype(np.float32)
