"""Scenario scores: how robust a candidate plan is to stiffness error (no rclpy).

A candidate (design ``S``, command ``D``) is tried on ``scenarios`` perturbed arms whose
stiffness is off the design by the training randomisation's sizes; its score is the share on
which the tendon commands alone (a few Gauss-Newton steps on ``D``) still reach the goal.
:func:`robust_choice` and :func:`plain_choice` pick the best-scored converged candidate of the
robust and the plain stage (the planner's module docstring, "Scenario-robust choice").
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from origami_ros.envs.randomisation import TRUE_STIFFNESS_RANGE, perturbed_arm_model
from origami_ros.envs.tasks import TaskSpec
from origami_ros.model import ForwardModel
from origami_ros.model.sensitivity import tip_jacobian

from .polish import polish
from .search import TARGET_MM, GoalSearch
from .settings import SETTINGS, PlannerSettings
from .tendon_paths import pad_paths, put_rows, simulate_paths, waypoint_path

if TYPE_CHECKING:
    from origami_ros.model import Equilibrium

__all__ = ['plain_choice', 'robust_choice', 'scenario_scores']


def scenario_scores(model: ForwardModel, S: np.ndarray, D: np.ndarray, goal: np.ndarray,
                    spec: TaskSpec, seed: int, n: int | None = None, rel: float | None = None,
                    abs_: float | None = None, tol_mm: float | None = None,
                    clearance_mm: float | None = None, iters: int | None = None,
                    top: int | None = None, key: np.ndarray | None = None) -> np.ndarray:
    """Share of ``n`` perturbed arms per design on which the commands alone reach the goal.

    Every design ``S[c]`` meets the same ``n`` relative and absolute errors (seeded); on each
    perturbed arm, ``D[c]`` is corrected by ``iters`` Gauss-Newton steps on the tip error
    (the exact tip Jacobian of each perturbed arm's equilibrium; straight quasi-static paths
    from ``D = 0``, all arms in one batched simulation), and the arm counts when some iterate
    is within ``tol_mm`` of the goal with its path ``clearance_mm`` beyond the collision
    clearance. An arm is simulated again only while it is undecided (not yet counted, and its
    command still moves); the others keep their result.

    With ``top``, a design stops being simulated (score NaN) once ``top`` others surely rank
    above it in ``np.lexsort((key, -score))`` whatever its undecided arms do; that ranking's
    ``top`` first and their scores are the full scoring's (``test_planner_speed.py``).

    Args:
        model: the nominal model (real force limit; the perturbed stiffness may leave the
            design range).
        S: (C, 3N) designs.
        D: (C, 3) their commands, mm.
        goal: (3,) mm.
        spec: the task (obstacles).
        seed: seed of the errors.
        n: perturbed arms per design (default ``scenarios`` of ``config/planner.yaml``).
        rel: relative stiffness error half-width (``scenario_rel``).
        abs_: absolute stiffness error half-width (``scenario_abs``).
        tol_mm: reach tolerance, mm (``scenario_tol_mm``).
        clearance_mm: path margin beyond the collision clearance, mm
            (``scenario_clearance_mm``).
        iters: Gauss-Newton steps (``scenario_iter``).

        top: how many best-ranked designs must be exact (None: all).
        key: (C,) the ranking's second key (default: zeros, so the index decides ties).

    Returns:
        (C,) scores in [0, 1]; NaN for a design ranked below ``top`` others.
    """
    st = SETTINGS
    n = st.scenarios if n is None else n
    rel = st.scenario_rel if rel is None else rel
    abs_ = st.scenario_abs if abs_ is None else abs_
    tol_mm = st.scenario_tol_mm if tol_mm is None else tol_mm
    clearance_mm = st.scenario_clearance_mm if clearance_mm is None else clearance_mm
    iters = st.scenario_iter if iters is None else iters
    S = np.atleast_2d(np.asarray(S, dtype=np.float64))
    D = np.atleast_2d(np.asarray(D, dtype=np.float64))
    C = S.shape[0]
    p = model.params
    St = _perturbed(S, n, rel, abs_, seed)
    wide = perturbed_arm_model(model)
    Dk = np.repeat(D, n, axis=0)

    def sim(idx: np.ndarray):
        return simulate_paths(wide, St[idx], pad_paths([waypoint_path(d) for d in Dk[idx]]),
                              spec.obstacles, p.clearance)

    eq, mc, conv = sim(np.arange(C * n))
    ok = (np.linalg.norm(eq.tip_position - goal, axis=1) < tol_mm) & (mc > clearance_mm) & conv
    ranked = _Ranking(C, n, top, key)
    for _ in range(iters):
        live = ~ok & conv & ranked.live_arms
        todo, steps = _gauss_newton_steps(wide, eq, goal, np.nonzero(live)[0])
        ranked.update(ok, todo)        # an arm without a step never moves later: decided
        keep = ranked.live_arms[todo]
        todo, steps = todo[keep], steps[keep]
        if todo.size == 0:
            break
        Dk[todo] = np.clip(Dk[todo] + steps, 0.0, p.d_max)
        sub, mc_s, conv_s = sim(todo)
        put_rows(eq, todo, sub)
        mc[todo], conv[todo] = mc_s, conv_s
        dist = np.linalg.norm(sub.tip_position - goal, axis=1)
        ok[todo] |= (dist < tol_mm) & (mc_s > clearance_mm) & conv_s
    score = ok.reshape(C, n).mean(axis=1)
    score[ranked.dropped] = np.nan
    return score


class _Ranking:
    """Which designs of :func:`scenario_scores` still need their arms simulated (``top``).

    ``dropped[c]``: ``top`` other designs are sure to rank above ``c`` (their lower bound, the
    arms counted, exceeds ``c``'s upper bound, counted plus undecided arms, or equals it and
    they come first by ``(key, index)``); ``live_arms``: the arms of the other designs.
    """

    def __init__(self, C: int, n: int, top: int | None, key: np.ndarray | None):
        self.C, self.n, self.top = C, n, top
        self.key = np.zeros(C) if key is None else np.asarray(key, dtype=np.float64)
        self.dropped = np.zeros(C, dtype=bool)
        self.live_arms = np.ones(C * n, dtype=bool)

    def update(self, ok: np.ndarray, moved: np.ndarray) -> None:
        """Bounds before this iteration's solves (``moved``: the arms that got a step).

        Only the arms that got a step may still count: an arm without one keeps its state, so
        it never gets one later.
        """
        if self.top is None or self.C <= self.top:
            return
        undecided = np.zeros(self.C * self.n, dtype=bool)
        undecided[moved] = True
        lo = ok.reshape(self.C, self.n).sum(axis=1)
        hi = lo + undecided.reshape(self.C, self.n).sum(axis=1)
        idx = np.arange(self.C)
        first = (self.key[:, None] < self.key[None, :]) | \
            ((self.key[:, None] == self.key[None, :]) & (idx[:, None] < idx[None, :]))
        above = (lo[:, None] > hi[None, :]) | ((lo[:, None] == hi[None, :]) & first)
        np.fill_diagonal(above, False)      # above[o, c]: o surely ranks above c
        self.dropped |= above.sum(axis=0) >= self.top
        self.live_arms = np.repeat(~self.dropped, self.n)


def _perturbed(S: np.ndarray, n: int, rel: float, abs_: float, seed: int) -> np.ndarray:
    """(C * n, 3N) stiffness of the perturbed arms: every design meets the same n errors."""
    C, nS = S.shape
    rng = np.random.default_rng(seed)
    err_rel = rng.uniform(-rel, rel, (n, nS))
    err_abs = rng.uniform(-abs_, abs_, (n, nS))
    return np.clip((S[:, None] * (1.0 + err_rel[None]) + err_abs[None]).reshape(C * n, nS),
                   *TRUE_STIFFNESS_RANGE)


def _gauss_newton_steps(model: ForwardModel, eq: Equilibrium, goal: np.ndarray, arms: np.ndarray):
    """Damped Gauss-Newton steps on D for ``arms`` of the batch ``eq``, at most 10 mm a tendon.

    Returns:
        ``(moved, steps)``: the arms whose Jacobian exists (the others cannot move: their
        command stays and so does their result) and their steps (len(moved), 3) mm.
    """
    J = np.zeros((len(arms), 3, 3))
    has = np.zeros(len(arms), dtype=bool)
    for j, a in enumerate(arms):
        try:
            J[j] = tip_jacobian(model, eq[a])[:, -3:]
            has[j] = True
        except ValueError:          # no Jacobian at this equilibrium: that arm stays
            pass
    arms, J = arms[has], J[has]
    r = goal - eq.tip_position[arms]
    JtJ = np.swapaxes(J, 1, 2) @ J + 1e-3 * np.eye(3)
    step = np.linalg.solve(JtJ, (np.swapaxes(J, 1, 2) @ r[:, :, None]))[:, :, 0]
    big = np.abs(step).max(axis=1, keepdims=True)
    step *= np.minimum(1.0, 10.0 / np.maximum(big, 1e-12))
    moving = np.any(step != 0.0, axis=1)
    return arms[moving], step[moving]


def robust_choice(goal: np.ndarray, spec: TaskSpec, model: ForwardModel, weak: ForwardModel,
                  ws: GoalSearch, S: np.ndarray, D: np.ndarray, dist: np.ndarray, deadline: float,
                  clearance_mm: float, seed: int, scenarios: int,
                  st: PlannerSettings = SETTINGS) -> GoalSearch | None:
    """The best-scored converged robust candidate that polishes (None: none does).

    The converged candidates' achieved commands on the weaker motors are scored (the
    ``scenario_scored`` closest to the goal) and polished best score first.
    """
    cand = np.nonzero(np.isfinite(dist) & (dist < spec.success_mm))[0]
    if cand.size == 0 or time.perf_counter() > deadline:
        return None
    eq, mc, conv = _refined(ws, cand, weak, S, D, spec, model.params.clearance)
    keep = conv & (mc > clearance_mm)
    cand = cand[keep]
    if cand.size == 0:
        return None
    D_a = np.asarray(eq.tendon_displacement)[keep]
    near = np.argsort(dist[cand], kind='stable')[:st.scenario_scored]   # the closest few
    cand, D_a = cand[near], D_a[near]
    # only the scenario_candidates best-ranked are polished: the others' scoring stops early
    score = scenario_scores(model, S[cand], D_a, goal, spec, seed, n=scenarios,
                            top=st.scenario_candidates, key=dist[cand])
    order = np.lexsort((dist[cand], -score))[:st.scenario_candidates]
    for o in order:
        i = cand[o]
        best = (dist[i], S[i].copy(), waypoint_path(D[i]), None, None, 'robust')
        ns = polish(goal, spec, model, weak, best, deadline, clearance_mm)
        if ns is not None:
            ns.scenario_score = float(score[o])
            ns.n_sims += ws.n_sims
            return ns
    return None


def _refined(search: GoalSearch, cand: np.ndarray, model: ForwardModel, S: np.ndarray,
             D: np.ndarray, spec: TaskSpec,
             clearance: float):
    """``simulate_paths`` of the candidates ``cand`` (straight paths to ``D``) on ``model``.

    Taken from the search's last refine when it returned these ``S`` and ``D`` (its
    candidates' solves, bit for bit the same), else simulated.
    """
    ref = search.refined
    if ref is not None and search.model is model and clearance == model.params.clearance \
            and len(ref[1]) == len(S):
        eq, mc, conv = ref
        if np.array_equal(eq.stiffness[cand], S[cand]) and \
                np.array_equal(eq.command[cand], D[cand]):
            return eq[cand], mc[cand], conv[cand]
    return simulate_paths(model, S[cand], pad_paths([waypoint_path(d) for d in D[cand]]),
                          spec.obstacles, clearance)


def plain_choice(search: GoalSearch, S: np.ndarray, D: np.ndarray, dist: np.ndarray, seed: int,
                 scenarios: int,
                 st: PlannerSettings = SETTINGS) -> None:
    """Make the best-scored converged plain candidate the search's plan.

    The candidates are the refined library starts within ``TARGET_MM`` of the goal (all
    within the success radius if none is) whose straight paths are collision-free; the
    ``2 * scenario_scored`` closest are scored with :func:`scenario_scores` and the best score
    (then the smaller distance) becomes ``search.best``, ``search.scenario_score`` its score.
    Nothing changes when no candidate converged.
    """
    spec, model = search.task, search.model
    ok = np.isfinite(dist) & (dist < spec.success_mm)
    if (ok & (dist < TARGET_MM)).any():
        ok &= dist < TARGET_MM
    cand = np.nonzero(ok)[0]
    if cand.size == 0 or search.time_left() <= 0:
        return
    eq, mc, conv = _refined(search, cand, model, S, D, spec, model.params.clearance)
    keep = conv & (mc > search.min_clearance_mm)
    if not keep.any():
        return
    cand, mc, tips = cand[keep], mc[keep], eq.tip_position[keep]
    near = np.argsort(dist[cand], kind='stable')[:2 * st.scenario_scored]
    # only the best-ranked one is kept: the others' scoring stops early (NaN)
    score = scenario_scores(model, S[cand[near]], D[cand[near]], search.goal, spec, seed,
                            n=scenarios, top=1, key=dist[cand[near]])
    first = np.lexsort((dist[cand[near]], -score))[0]
    o = near[first]
    i = cand[o]
    search.best = (float(dist[i]), S[i].copy(), waypoint_path(D[i]), tips[o].copy(),
                   float(mc[o]), 'library')
    search.scenario_score = float(score[first])
