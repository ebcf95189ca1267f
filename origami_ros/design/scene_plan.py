"""Planning in a scene given at run time (pure logic, no rclpy; ``docs/scenes.md``).

    spec = spec_with_scene(load_task('reach'), scene)
    plan = plan_in_scene(goal, spec)

The planner (:func:`origami_ros.design.plan_reach`) takes the scene's boxes as the task's
obstacles; what changes is its warm starts. The shipped design libraries were built
collision-free for one task's walls, so for another scene :func:`scene_libraries` pools the
libraries of every task (plain and robust), takes the entries whose tips are nearest the goal
and keeps those whose straight tendon path stays clear of the scene's boxes (one batched
simulation). Where none survive, the nearest entries are kept anyway (the planner's path search
and its global CMA-ES fallback handle a colliding start).

:func:`cem_plan` is a plain cross-entropy search over (S, D) with straight paths: the baseline
the scene evaluation reports the planner's feasible fraction beside.
"""
from __future__ import annotations

import time
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np

from origami_ros.envs.tasks import TaskSpec, load_task, task_names
from origami_ros.model import ForwardModel

from .library import DesignLibrary, load_library
from .planner import PLAIN_CLEARANCE_MM, ReachPlan, check_goal, plan_reach
from .tendon_paths import pad_paths, simulate_paths, waypoint_path

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from origami_ros.envs.scene import Scene

__all__ = ['spec_with_scene', 'scene_libraries', 'plan_in_scene', 'cem_plan', 'POOL_NEAREST']

POOL_NEAREST = 32   # library entries nearest the goal that are checked against the scene


def spec_with_scene(spec: TaskSpec | str, scene: Scene | None) -> TaskSpec:
    """The task with the scene's boxes as its obstacles (the scene replaces the task's walls).

    Args:
        spec: a ``TaskSpec`` or a task name (its goal region, episode settings and name stay).
        scene: a :class:`~origami_ros.envs.scene.Scene` (or None: the task unchanged).
    """
    spec = spec if isinstance(spec, TaskSpec) else load_task(spec)
    if scene is None:
        return spec
    return replace(spec, obstacles=tuple(scene.boxes))


def _pool(n_modules: int, robust: bool) -> DesignLibrary | None:
    key = (n_modules, robust)
    if key not in _POOLS:
        libs = [load_library(t, n_modules, robust=robust) for t in task_names()]
        libs = [lib for lib in libs if lib is not None and len(lib)]
        _POOLS[key] = None if not libs else DesignLibrary(
            stiffness=np.concatenate([lib.stiffness for lib in libs]),
            displacement=np.concatenate([lib.displacement for lib in libs]),
            tip=np.concatenate([lib.tip for lib in libs]), task='pool')
    return _POOLS[key]


_POOLS: dict = {}


def _scene_view(pool: DesignLibrary | None, goal: ArrayLike, spec: TaskSpec, model: ForwardModel,
                k: int, margin_mm: float) -> DesignLibrary | None:
    if pool is None:
        return None
    idx = pool.nearest(goal, k)
    S, D = pool.stiffness[idx], pool.displacement[idx]
    if spec.obstacles:
        _, mc, conv = simulate_paths(model, S, pad_paths([waypoint_path(d) for d in D]),
                                     spec.obstacles, model.params.clearance)
        ok = conv & (mc > margin_mm)
        if ok.any():
            idx = idx[ok]
    return DesignLibrary(stiffness=pool.stiffness[idx], displacement=pool.displacement[idx],
                         tip=pool.tip[idx], task=f'{spec.name}+scene')


def scene_libraries(goal: ArrayLike, spec: TaskSpec, model: ForwardModel | None = None,
                    k: int = POOL_NEAREST) -> tuple[DesignLibrary | None, DesignLibrary | None]:
    """Warm starts for ``goal`` in the scene of ``spec``: ``(plain, robust)`` libraries.

    The ``k`` entries of all shipped libraries (every task's) whose tips are nearest the goal,
    less those whose straight path comes within the plain planner's margin of a box (all kept
    when none is clear).
    """
    model = model or ForwardModel(n_modules=spec.n_modules)
    goal = check_goal(goal)
    plain = _scene_view(_pool(spec.n_modules, False), goal, spec, model, k, PLAIN_CLEARANCE_MM)
    robust = _scene_view(_pool(spec.n_modules, True), goal, spec, model, k, PLAIN_CLEARANCE_MM)
    return plain, robust


def plan_in_scene(goal_mm: ArrayLike, spec: TaskSpec, seed: int = 0, time_limit_s: float = 10.0,
                  model: ForwardModel | None = None, **kw: Any) -> ReachPlan:
    """:func:`~origami_ros.design.plan_reach` with the scene's warm starts (module docstring).

    ``spec`` carries the scene (:func:`spec_with_scene`); the time spent choosing the warm
    starts counts in ``solve_s`` and in the time limit.
    """
    t0 = time.perf_counter()
    c0 = time.process_time()
    model = model or ForwardModel(n_modules=spec.n_modules)
    plain, robust = scene_libraries(goal_mm, spec, model)
    left = max(float(time_limit_s) - (time.perf_counter() - t0), 0.1)
    plan = plan_reach(goal_mm, spec, seed=seed, time_limit_s=left, model=model, library=plain,
                      robust_library=robust, **kw)
    plan.solve_s = time.perf_counter() - t0
    plan.stats['cpu_s'] = time.process_time() - c0
    plan.stats['warm_starts'] = {'plain': 0 if plain is None else len(plain),
                                 'robust': 0 if robust is None else len(robust)}
    return plan


def cem_plan(goal_mm: ArrayLike, spec: TaskSpec, seed: int = 0, cpu_limit_s: float = 4.0,
             model: ForwardModel | None = None, pop: int = 48, elite: int = 8,
             clearance_mm: float = PLAIN_CLEARANCE_MM) -> dict:
    """Cross-entropy search over the scaled (S, D), straight paths from D = 0 (a baseline).

    Each generation draws ``pop`` candidates from a diagonal Gaussian (starting at the range's
    centre, std half the range), simulates their straight paths in the scene, scores
    ``distance + 100 * collision depth + 20 * (path not clear by clearance_mm)`` and refits the
    Gaussian to the ``elite`` best, until a candidate is within the success radius with a clear
    path, or ``cpu_limit_s`` of this process's CPU time is spent (CPU, not wall-clock, so that
    a loaded machine does not shrink its budget).

    Returns:
        ``{'feasible', 'final_distance_mm', 'stiffness', 'tendon_path', 'solve_s', 'cpu_s',
    'n_sims'}``.
    """
    t0 = time.perf_counter()
    c0 = time.process_time()
    goal = check_goal(goal_mm)
    model = model or ForwardModel(n_modules=spec.n_modules)
    p = model.params
    nS = model.n_stiffness
    lo = np.concatenate([np.full(nS, p.s_min), np.zeros(3)])
    hi = np.concatenate([np.full(nS, p.s_max), np.full(3, p.d_max)])
    mu, sd = np.zeros(nS + 3), np.full(nS + 3, 0.5)
    rng = np.random.default_rng(seed)
    best = (np.inf, None, None, np.inf)
    n_sims = 0
    while time.process_time() - c0 < cpu_limit_s:
        X = np.clip(mu + sd * rng.standard_normal((pop, nS + 3)), -1.0, 1.0)
        z = lo + (X + 1.0) * 0.5 * (hi - lo)
        S, D = z[:, :nS], z[:, nS:]
        paths = [waypoint_path(d) for d in D]
        eq, mc, conv = simulate_paths(model, S, pad_paths(paths), spec.obstacles, p.clearance)
        n_sims += pop
        dist = np.linalg.norm(eq.tip_position - goal, axis=1)
        clear = conv & (mc > clearance_mm)
        f = dist + 100.0 * np.maximum(0.0, -mc) + 20.0 * ~clear
        f = np.where(np.isfinite(f), f, 1e9)
        order = np.argsort(f)
        for i in order[:1]:
            if clear[i] and dist[i] < best[0]:
                best = (float(dist[i]), S[i].copy(), paths[i], float(mc[i]))
        if best[0] < spec.success_mm:
            break
        el = X[order[:elite]]
        mu = el.mean(axis=0)
        sd = np.maximum(el.std(axis=0), 0.02)
    return {'feasible': bool(best[0] < spec.success_mm), 'final_distance_mm': best[0],
            'stiffness': best[1], 'tendon_path': best[2], 'solve_s': time.perf_counter() - t0,
            'cpu_s': time.process_time() - c0, 'n_sims': n_sims}
