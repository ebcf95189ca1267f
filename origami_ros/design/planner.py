"""Inverse design: a stiffness and a tendon path that reach a goal (pure logic, no rclpy).

    plan = plan_reach([-50, 0, 50], 'one_obstacle')
    plan.feasible, plan.stiffness, plan.tendon_path, plan.final_distance_mm

Method
------
The unknowns are the design ``S`` (3N stiffnesses in ``[0.4, 2.5]``) and the final tendon
displacements ``D`` (3, in ``[0, 170]`` mm); the arm reaches ``D`` quasi-statically from the
straight arm along a tendon path of 5 mm steps. One design's reachable set near the goal
regions is a thin sheet (the force limit stalls the tendons, stiff joints never fold), so the
design must be chosen with ``D``, and a random (S, D) almost never lands behind a wall.

1. **Warm starts from a design library** (:mod:`origami_ros.design.library`): a seeded,
   precomputed set of (S, D, tip) triples with collision-free straight paths whose tips cover
   the task's goal region. The ``n_starts`` entries whose tips are nearest the goal start the
   search (in parallel, one batch).
2. **Levenberg-Marquardt on (S, D)** (3 residuals, 3N + 3 unknowns, minimum-norm damped steps
   in scaled coordinates, clipped to the bounds): the tip Jacobian comes from the model
   (:mod:`origami_ros.model.sensitivity`), each iterate is re-simulated along its whole path
   from ``D = 0`` (the equilibrium the arm really reaches, collision checked at every step).
   A candidate whose path collides is pulled back to its last collision-free iterate.
3. **Path search**: when the straight path to a candidate's ``D`` collides, paths through one
   waypoint (tendons pulled in sequence, or partly) are tried, each simulated and checked.
4. **Global fallback**: when no warm start converges (an empty library, or a goal far from
   every entry) CMA-ES (``cma``) over the scaled (S, D) searches within the time limit,
   and its best candidate is refined as in 2.

A plan is ``feasible`` only when its simulated final tip is within ``success_mm`` (3 mm) of the
goal and the margin to every obstacle stays positive at every step of its path; otherwise it
is reported infeasible with the closest collision-free tip found (``closest_tip``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import cma
import numpy as np

from origami_ros.envs.tasks import TaskSpec, load_task
from origami_ros.model import ForwardModel
from origami_ros.model.sensitivity import tip_jacobian

from .library import DesignLibrary, load_library
from .paths import pad_paths, simulate_paths, waypoint_path

D_SCALE = 60.0     # mm per unit of the scaled displacement coordinate (S is used as it is)
TARGET_MM = 0.5    # refinement stops below this distance (well inside the 3 mm success radius)


@dataclass
class ReachPlan:
    """A design and tendon path for one goal.

    Attributes:
        goal_mm: (3,) the goal, mm.
        task: task name.
        stiffness: (3N,) design.
        tendon_path: (K, 3) commanded displacements, mm: row 0 is D = 0, each row changes every
            tendon by at most 5 mm, all in [0, d_max].
        final_tip: (3,) simulated tip at the end of the path, mm.
        final_distance_mm: distance of ``final_tip`` to the goal, mm.
        min_clearance_mm: smallest margin to collision over every step of the path, mm
            (``inf`` without obstacles; negative: a collision).
        feasible: final distance < success radius and no collision anywhere on the path.
        closest_tip: (3,) the closest collision-free tip found (for an infeasible goal the
            closest reachable point the search saw; equals ``final_tip`` when feasible).
        solve_s: wall-clock planning time, s.
        method: how the plan was found (``library``, ``waypoint``, ``cma``, or ``none``).
    """

    goal_mm: np.ndarray
    task: str
    stiffness: np.ndarray
    tendon_path: np.ndarray
    final_tip: np.ndarray
    final_distance_mm: float
    min_clearance_mm: float
    feasible: bool
    closest_tip: np.ndarray
    solve_s: float
    method: str = 'library'
    stats: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready dict (lists of floats)."""
        out = {}
        for k, v in self.__dict__.items():
            if isinstance(v, np.ndarray):
                out[k] = np.round(v.astype(float), 6).tolist()
            elif isinstance(v, (float, np.floating)):
                out[k] = float(v) if np.isfinite(v) else None
            else:
                out[k] = v
        return out


def check_goal(goal_mm) -> np.ndarray:
    """The goal as a (3,) float array; ``ValueError`` unless three finite numbers."""
    try:
        g = np.asarray(goal_mm, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as e:
        raise ValueError(f'goal must be three finite numbers (mm), got {goal_mm!r}') from e
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ValueError(f'goal must be three finite numbers (mm), got {goal_mm!r}')
    return g


class _Search:
    """State shared by the stages of one planning call."""

    def __init__(self, goal, task: TaskSpec, model: ForwardModel, deadline: float):
        self.goal = goal
        self.task = task
        self.model = model
        self.deadline = deadline
        p = model.params
        self.lo = np.concatenate([np.full(model.n_stiffness, p.s_min), np.zeros(3)])
        self.hi = np.concatenate([np.full(model.n_stiffness, p.s_max), np.full(3, p.d_max)])
        self.best = None           # (dist, S, path, tip, clearance, method) of the best feasible
        self.closest = None        # (dist, tip, S, path, clearance) closest collision-free tip
        self.n_sims = 0

    def time_left(self) -> float:
        return self.deadline - time.perf_counter()

    def evaluate(self, S, paths, method: str):
        """Simulate paths (list of (K, 3)) for designs S (B, 3N); record the best results."""
        S = np.atleast_2d(S)
        eq, mc, conv = simulate_paths(self.model, S, pad_paths(paths), self.task.obstacles,
                                      self.model.params.clearance)
        self.n_sims += len(S)
        dist = np.linalg.norm(eq.tip_position - self.goal, axis=1)
        free = (mc > 0) & conv
        for i in np.where(free)[0]:
            if self.closest is None or dist[i] < self.closest[0]:
                self.closest = (dist[i], eq.tip_position[i].copy(), S[i].copy(), paths[i],
                                mc[i])
            if dist[i] < self.task.success_mm and (self.best is None or dist[i] < self.best[0]):
                self.best = (dist[i], S[i].copy(), paths[i], eq.tip_position[i].copy(), mc[i],
                             method)
        return eq, dist, mc, free

    def done(self) -> bool:
        return self.best is not None and self.best[0] < TARGET_MM

    # ----------------------------------------------------------------- refinement
    def refine(self, S, D, method: str, max_iter: int = 12):
        """Levenberg-Marquardt on (S, D) for a batch of starts, straight paths from D = 0."""
        S = np.array(S, dtype=np.float64)
        D = np.array(D, dtype=np.float64)
        B = len(S)
        lam = np.full(B, 1e-3)
        scale = np.concatenate([np.ones(self.model.n_stiffness), np.full(3, D_SCALE)])
        eq, dist, mc, free = self.evaluate(S, [waypoint_path(d) for d in D], method)
        active = free.copy()
        for _ in range(max_iter):
            if self.done() or not active.any() or self.time_left() <= 0:
                break
            ia = np.where(active)[0]
            # d tip / d scaled z, by implicit differentiation through each equilibrium
            J = np.stack([tip_jacobian(self.model, eq[i]) for i in ia]) * scale
            r = self.goal - eq.tip_position[ia]                   # (b, 3)
            JJt = J @ np.swapaxes(J, 1, 2)
            step = np.empty((len(ia), J.shape[2]))
            for n, i in enumerate(ia):
                M = JJt[n] + (lam[i] * np.trace(JJt[n]) / 3.0 + 1e-9) * np.eye(3)
                step[n] = J[n].T @ np.linalg.solve(M, r[n])
            # trust region: at most 0.4 in S and 0.4 * D_SCALE mm in D per iteration
            m = np.abs(step).max(axis=1, keepdims=True)
            step *= np.minimum(1.0, 0.4 / np.maximum(m, 1e-12))
            z = np.concatenate([S[ia], D[ia]], axis=1) + step * scale
            z = np.clip(z, self.lo, self.hi)
            S_new, D_new = z[:, :self.model.n_stiffness], z[:, self.model.n_stiffness:]
            eq_n, dist_n, mc_n, free_n = self.evaluate(S_new, [waypoint_path(d) for d in D_new],
                                                       method)
            better = free_n & (dist_n < dist[ia])
            for n, i in enumerate(ia):
                if better[n]:
                    S[i], D[i] = S_new[n], D_new[n]
                    dist[i] = dist_n[n]
                    lam[i] = max(lam[i] * 0.3, 1e-6)
                else:
                    lam[i] *= 10.0
                    if lam[i] > 1e3:
                        active[i] = False
            keep = np.where(better)[0]
            if len(keep):
                eq_upd = eq_n[keep]
                for name in eq.__dict__:
                    getattr(eq, name)[ia[keep]] = getattr(eq_upd, name)
        return S, D, dist

    # ----------------------------------------------------------------- path search
    def waypoints(self, S, D, method: str = 'waypoint'):
        """Paths through one waypoint to D for designs whose straight path collides."""
        masks = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1], [0, 1, 1]],
                         float)
        cands_S, cands_P = [], []
        for s, d in zip(S, D):
            for m in masks:
                cands_S.append(s)
                cands_P.append(waypoint_path([d * m, d]))
            for f in (0.5, 0.75):
                for m in masks[:3]:
                    cands_S.append(s)
                    cands_P.append(waypoint_path([d * np.where(m > 0, 1.0, f), d]))
        if cands_S:
            self.evaluate(np.array(cands_S), cands_P, method)

    # ----------------------------------------------------------------- global search
    def cma(self, seed: int, popsize: int = 24):
        """CMA-ES over the scaled (S, D) with straight paths; returns its best (S, D)."""
        nS = self.model.n_stiffness
        mid = 0.5 * (self.lo + self.hi)
        half = 0.5 * (self.hi - self.lo)
        es = cma.CMAEvolutionStrategy(np.zeros(nS + 3), 0.5,
                                      {'popsize': popsize, 'seed': seed + 1, 'verbose': -9,
                                       'bounds': [-1.0, 1.0]})
        best = (np.inf, None)
        while not es.stop() and self.time_left() > 0 and not self.done():
            X = np.asarray(es.ask())
            z = mid + half * np.clip(X, -1.0, 1.0)
            S, D = z[:, :nS], z[:, nS:]
            _, dist, mc, free = self.evaluate(S, [waypoint_path(d) for d in D], 'cma')
            f = dist + 100.0 * np.maximum(0.0, -mc) + 20.0 * ~free
            es.tell(list(X), list(f))
            i = int(np.argmin(f))
            if f[i] < best[0]:
                best = (f[i], (S[i].copy(), D[i].copy()))
            if best[0] < self.task.success_mm:
                break
        return best[1]


def plan_reach(goal_mm, task: str | TaskSpec, n_modules: int = 5, seed: int = 0,
               time_limit_s: float = 10.0, *, model: ForwardModel | None = None,
               library: DesignLibrary | None = None, n_starts: int = 6) -> ReachPlan:
    """A stiffness and a collision-free quasi-static tendon path that reach ``goal_mm``.

    Args:
        goal_mm: (3,) goal in the world frame, mm.
        task: task name (``reach``, ``one_obstacle``, ``two_obstacles``) or a ``TaskSpec``;
            its obstacles are avoided along the whole path.
        n_modules: number of modules N.
        seed: seed of the global (CMA-ES) fallback; the result is deterministic given it.
        time_limit_s: wall-clock budget, s; the best plan found so far is returned when it runs
            out.
        model: forward model (default: a new one with ``config/model.yaml``).
        library: warm-start library (default: the shipped one for the task, if any).
        n_starts: number of library entries refined in parallel.

    Returns:
        The :class:`ReachPlan`; ``feasible`` False (with ``closest_tip``) when none was found.

    Raises:
        ValueError: the goal is not three finite numbers, the task is unknown, or the time
            limit is not positive.
    """
    t0 = time.perf_counter()
    goal = check_goal(goal_mm)
    spec = task if isinstance(task, TaskSpec) else load_task(task, n_modules=n_modules)
    if not (np.isfinite(time_limit_s) and time_limit_s > 0):
        raise ValueError(f'time_limit_s must be a positive number of seconds, '
                         f'got {time_limit_s!r}')
    model = model or ForwardModel(n_modules=spec.n_modules)
    if library is None:
        library = load_library(spec.name, spec.n_modules)
    search = _Search(goal, spec, model, t0 + float(time_limit_s))
    stage_tried = []
    if library is not None and len(library):
        idx = library.nearest(goal, n_starts)
        stage_tried.append('library')
        S, D, dist = search.refine(library.stiffness[idx], library.displacement[idx], 'library')
        if not search.done() and search.time_left() > 0:
            # colliding or stalled candidates: other paths to the refined displacements
            order = np.argsort(dist)[:3]
            stage_tried.append('waypoint')
            search.waypoints(S[order], D[order])
    if search.best is None and search.time_left() > 0:
        stage_tried.append('cma')
        start = search.cma(seed)
        if start is not None and search.best is None and search.time_left() > 0:
            search.refine(start[0][None], start[1][None], 'cma')
    return _result(search, spec, goal, t0, stage_tried)


def _result(search: _Search, spec: TaskSpec, goal, t0: float, stages) -> ReachPlan:
    n = search.model.n_stiffness
    stats = {'simulated_paths': search.n_sims, 'stages': stages}
    if search.best is not None:
        dist, S, path, tip, mc, method = search.best
        return ReachPlan(goal_mm=goal, task=spec.name, stiffness=S, tendon_path=path,
                         final_tip=tip, final_distance_mm=float(dist), min_clearance_mm=float(mc),
                         feasible=True, closest_tip=tip, solve_s=time.perf_counter() - t0,
                         method=method, stats=stats)
    if search.closest is None:   # nothing collision-free seen: the straight arm is
        p = search.model.params
        straight = search.model.straight(np.full(n, p.s_max))
        tip = straight.tip_position
        search.closest = (float(np.linalg.norm(tip - goal)), tip, np.full(n, p.s_max),
                          np.zeros((1, 3)), float('inf'))
    dist, tip, S, path, mc = search.closest
    return ReachPlan(goal_mm=goal, task=spec.name, stiffness=S, tendon_path=path,
                     final_tip=tip, final_distance_mm=float(dist), min_clearance_mm=float(mc),
                     feasible=False, closest_tip=tip, solve_s=time.perf_counter() - t0,
                     method='none', stats=stats)
