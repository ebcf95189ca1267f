"""One goal's search over designs and tendon paths: the stages the planner runs (no rclpy).

:class:`GoalSearch` keeps the best feasible and the closest collision-free result of every
simulated path; its stages are a Levenberg-Marquardt refinement of (S, D) on the implicit tip
Jacobian (:meth:`GoalSearch.refine`), one-waypoint paths around an obstacle
(:meth:`GoalSearch.waypoints`) and a global CMA-ES (:meth:`GoalSearch.cma`).
:mod:`origami_ros.design.planner` orchestrates them; :mod:`origami_ros.design.library` seeds
its libraries with the CMA-ES.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING

import cma
import numpy as np

from origami_ros.envs.tasks import TaskSpec
from origami_ros.model import ForwardModel
from origami_ros.model.sensitivity import tip_jacobian

from .tendon_paths import pad_paths, simulate_paths, waypoint_path

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from origami_ros.model import Equilibrium

    from .settings import PlannerSettings

__all__ = ['GoalSearch', 'D_SCALE', 'TARGET_MM', 'cma_start']

D_SCALE = 60.0     # mm per unit of the scaled displacement coordinate (S is used as it is)
TARGET_MM = 0.5    # refinement stops below this distance (well inside the 3 mm success radius)


def design_bounds(model: ForwardModel) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint design range (3N lows, 3N highs) the planner searches.

    The model's ``design_range`` when it has one (the controller model of an arm file: what its
    joints can reach, :func:`origami_ros.calibration.control.controller_model`), else the model's
    ``[s_min, s_max]`` for every joint.
    """
    p = model.params
    rng = getattr(model, 'design_range', None)
    if rng is None:
        return np.full(model.n_stiffness, p.s_min), np.full(model.n_stiffness, p.s_max)
    return np.asarray(rng[0], float), np.asarray(rng[1], float)


def cma_start(search: GoalSearch, st: PlannerSettings) -> dict:
    """Where the global CMA-ES starts (:meth:`GoalSearch.cma`'s ``start`` and ``sigma``).

    At the closest collision-free candidate of the earlier stages (its design and its path's
    final command), step ``cma_local_sigma``, when that tip came within ``cma_local_mm`` of the
    goal; else (no such candidate, ``cma_local_mm`` 0: an empty library, a goal far from every
    entry) from the middle of the range with step 0.5, as the global search always did. On
    the goals that reach the fallback with a library, the global search converged farther
    from the goal than the library's closest tip (all 7 measured, docs/any_goal.md).
    """
    c = search.closest
    if c is None or not st.cma_local_mm > 0.0 or not c[0] < st.cma_local_mm:
        return {}
    return {'start': (np.asarray(c[2], float), np.asarray(c[3][-1], float)),
            'sigma': st.cma_local_sigma}


class GoalSearch:
    """State shared by the stages of one planning call (and the library's seed searches).

    Args:
        goal: (3,) the goal, mm.
        task: the task (obstacles, success radius).
        model: the forward model the paths are simulated on.
        deadline: ``time.perf_counter()`` value after which the search stops.
        min_clearance_mm: a path must keep more than this beyond the collision clearance, mm.
    """

    def __init__(self, goal: np.ndarray, task: TaskSpec, model: ForwardModel, deadline: float,
                 min_clearance_mm: float = 0.0):
        self.goal = goal
        self.min_clearance_mm = float(min_clearance_mm)   # a path must keep more than this
        self.task = task
        self.model = model
        self.deadline = deadline
        p = model.params
        s_lo, s_hi = design_bounds(model)
        self.lo = np.concatenate([s_lo, np.zeros(3)])
        self.hi = np.concatenate([s_hi, np.full(3, p.d_max)])
        self.best = None           # (dist, S, path, tip, clearance, method) of the best feasible
        self.closest = None        # (dist, tip, S, path, clearance) closest collision-free tip
        self.n_sims = 0
        self.force_margin: float | None = None   # set by the robust stage on its plan
        self.scenario_score: float | None = None  # set by the scenario-robust choice
        self.need = 1              # stop refining once this many candidates are within TARGET_MM
        self.converged = 0         # candidates of the last refine within TARGET_MM
        # the last refine's candidates as it returned them: (final equilibria, path clearance
        # (mm, the model's collision clearance), every solve converged), as simulate_paths of
        # their straight paths gives them (the choices of the scenario stages reuse them)
        self.refined = None
        self._conv = None          # the last evaluate's converged flags

    def time_left(self) -> float:
        """Seconds to the deadline (negative: past it)."""
        return self.deadline - time.perf_counter()

    def evaluate(self, S: ArrayLike, paths: list[np.ndarray],
                 method: str) -> tuple[Equilibrium, np.ndarray, np.ndarray, np.ndarray]:
        """Simulate paths (list of (K, 3)) for designs S (B, 3N); record the best results."""
        S = np.atleast_2d(S)
        eq, mc, conv = simulate_paths(self.model, S, pad_paths(paths), self.task.obstacles,
                                      self.model.params.clearance)
        self.n_sims += len(S)
        self._conv = conv
        dist = np.linalg.norm(eq.tip_position - self.goal, axis=1)
        free = (mc > self.min_clearance_mm) & conv
        for i in np.where(free)[0]:
            if self.closest is None or dist[i] < self.closest[0]:
                self.closest = (dist[i], eq.tip_position[i].copy(), S[i].copy(), paths[i],
                                mc[i])
            if dist[i] < self.task.success_mm and (self.best is None or dist[i] < self.best[0]):
                self.best = (dist[i], S[i].copy(), paths[i], eq.tip_position[i].copy(), mc[i],
                             method)
        return eq, dist, mc, free

    def done(self) -> bool:
        """Whether the best plan is within ``TARGET_MM`` and enough candidates converged."""
        return self.best is not None and self.best[0] < TARGET_MM and self.converged >= self.need

    # ----------------------------------------------------------------- refinement
    def refine(self, S: ArrayLike, D: ArrayLike, method: str, max_iter: int = 12,
               free_s: bool = True,
               reuse_jacobians: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Levenberg-Marquardt on (S, D) for a batch of starts, straight paths from D = 0.

        With ``free_s`` False only ``D`` moves (the design is kept). A candidate whose step was
        rejected keeps its equilibrium, so its tip Jacobian is kept too (``reuse_jacobians``;
        False evaluates it again every iteration, the same numbers: ``test_planner_refine.py``).
        """
        S = np.array(S, dtype=np.float64)
        D = np.array(D, dtype=np.float64)
        B = len(S)
        lam = np.full(B, 1e-3)
        scale = np.concatenate([np.full(self.model.n_stiffness, 1.0 if free_s else 0.0),
                                np.full(3, D_SCALE)])
        eq, dist, mc, free = self.evaluate(S, [waypoint_path(d) for d in D], method)
        mc, conv = mc.copy(), self._conv.copy()
        active = free.copy()
        self.converged = int((free & (dist < TARGET_MM)).sum())
        # d tip / d scaled z, by implicit differentiation through each equilibrium; a candidate
        # whose step was rejected keeps its equilibrium, so its Jacobian is the one it had
        # (stale: evaluate it at the candidate's current equilibrium)
        Jz = np.zeros((B, 3, len(scale)))
        stale = np.ones(B, dtype=bool)
        for _ in range(max_iter):
            if self.done() or not active.any() or self.time_left() <= 0:
                break
            ia = np.where(active)[0]
            for i in ia[stale[ia]]:
                Jz[i] = tip_jacobian(self.model, eq[i]) * scale
            stale[ia] = not reuse_jacobians
            J = Jz[ia]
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
            conv_n = self._conv
            better = free_n & (dist_n < dist[ia])
            for n, i in enumerate(ia):
                if better[n]:
                    S[i], D[i] = S_new[n], D_new[n]
                    dist[i] = dist_n[n]
                    stale[i] = True
                    lam[i] = max(lam[i] * 0.3, 1e-6)
                else:
                    lam[i] *= 10.0
                    if lam[i] > 1e3:
                        active[i] = False
            # an iterate only replaces a collision-free one, so dist stays collision-free where
            # the start was
            self.converged = int((free & (dist < TARGET_MM)).sum())
            keep = np.where(better)[0]
            if len(keep):
                eq_upd = eq_n[keep]
                for name in eq.__dict__:
                    getattr(eq, name)[ia[keep]] = getattr(eq_upd, name)
                mc[ia[keep]], conv[ia[keep]] = mc_n[keep], conv_n[keep]
        self.refined = (eq, mc, conv)
        return S, D, dist

    # ----------------------------------------------------------------- path search
    def waypoints(self, S: np.ndarray, D: np.ndarray, method: str = 'waypoint') -> None:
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
    def cma(self, seed: int, popsize: int = 24, tolx: float = 0.0, patience: int = 10,
            start: tuple[np.ndarray, np.ndarray] | None = None,
            sigma: float = 0.5) -> tuple[np.ndarray, np.ndarray] | None:
        """CMA-ES over the scaled (S, D) with straight paths; returns its best (S, D).

        It starts at the middle of the range (``start`` None) or at ``start`` = (S, D) (the
        planner's local start: the closest collision-free candidate of the earlier stages),
        with step ``sigma`` in the scaled ``[-1, 1]`` coordinates.

        ``tolx`` > 0 also ends the search once it has converged without result: every
        coordinate's step (``sigma`` times the root of the covariance's diagonal) is below
        ``tolx`` in the scaled ``[-1, 1]`` coordinates and the closest collision-free tip of
        the search (:attr:`closest`, what an infeasible plan reports) has not come closer for
        ``patience`` generations. Until then the search is the same as with ``tolx`` 0, which
        only the time limit, a plan or ``cma``'s own criteria end.
        """
        nS = self.model.n_stiffness
        mid = 0.5 * (self.lo + self.hi)
        half = 0.5 * (self.hi - self.lo)
        x0 = np.zeros(nS + 3) if start is None else np.clip(
            (np.concatenate([start[0], start[1]]) - mid) / half, -1.0, 1.0)
        es = cma.CMAEvolutionStrategy(x0, sigma,
                                      {'popsize': popsize, 'seed': seed + 1, 'verbose': -9,
                                       'bounds': [-1.0, 1.0]})
        best = (np.inf, None)
        closest, still = np.inf, 0          # the closest tip so far; generations it stayed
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
            c = self.closest[0] if self.closest is not None else np.inf
            still = still + 1 if c >= closest else 0
            closest = min(closest, c)
            if tolx > 0 and still >= patience and float(np.max(es.stds)) < tolx:
                break                       # converged, and no closer tip for a while
        return best[1]
