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
goal and the margin to every obstacle stays above ``plain_clearance_mm`` at every step of its
path; otherwise it is reported infeasible with the closest such tip found (``closest_tip``).
``plain_clearance_mm`` defaults to the command guard's shield margin (0.5 mm beyond the 1 mm
collision clearance, ``config/safety_shield.yaml``): a plan closer to a wall than that is one
the guarded closed loop cannot follow (on 64 held-out ``two_obstacles`` goals the
three plans that even the exact arm missed with the guard passed 0.00-0.06 mm from the
clearance, and the shield held the arm 3.1-4.8 mm short). Where only such a plan exists the
goal is reported infeasible; ``plain_clearance_mm=0`` restores the older plans.

Robust plans
------------
Near the goal regions almost every plain plan ends with one to three tendons stalled at the
force limit: the tip is then set by the design alone (a stalled tendon's command moves
nothing), so the goal lies on a thin force-limited sheet, and an arm whose stiffness is 10 %
off cannot reach it with any command. A robust plan reaches the goal with every tendon taut
and at most ``(1 - force_margin)`` of the force limit (default 0.2: 80 %), so the closed loop
(the command guard's corrector) can move the tip in all three directions on a stiffer or
softer arm; and its path keeps ``clearance_margin_mm`` (1 mm) beyond the collision clearance,
more than the guard's shield demands (0.5 mm), so the shield does not stop a perturbed arm
short of the goal. Two more stages (``stats['robust']`` says whether one of them gave the
plan):

5. **Robust stage**, before 1-4: the search of 2 on a model whose force limit is
   ``(1 - force_margin)`` of the real one (the weaker motors stall where the real ones still
   have the margin), from the ``ROBUST_STARTS`` nearest entries of the robust library
   (:func:`~origami_ros.design.library.load_library` ``robust=True``, built on the weaker
   motors), paths ``clearance_margin_mm`` clear. The plan found is then commanded on the real
   model as what the weaker motors *achieved* (a stalled tendon's command pulled back to its
   achieved displacement: the same chords, now with every tendon taut below the margin), and
   ``D`` alone is polished by Levenberg-Marquardt on the real model. A plan whose polish
   stalls a tendon is not robust.
6. **Continuation**, after 1-4 when 5 found nothing within ``ROBUST_TIME_SHARE`` of the time
   limit: the plain plan of 1-4, re-solved on motors weaker in steps of
   ``CONTINUATION_STEP``, each step polished as in 5; the largest margin reached is
   returned, else the plain plan.

Scenario-robust choice
----------------------
The robust stage's starts converge to many designs that reach the goal, and they are not
equally robust: on perturbed arms (stiffness off the design by the training randomisation's
±10 % and ±0.05) the share on which the tendon commands alone still reach the goal ranged from
0.44 to 1.00 among the candidates for one held-out ``one_obstacle`` goal (the first converged
one, the older choice, scored 0.44). So the robust stage refines until ``SCENARIO_CANDIDATES``
starts are within ``TARGET_MM`` (or its iterations or time run out), scores the
``SCENARIO_SCORED`` closest converged candidates with :func:`scenario_scores` (``SCENARIOS``
seeded perturbed arms, a few Gauss-Newton steps on ``D`` each, all in one batch) and polishes
them best score first; the first that polishes is the plan (``stats['scenario_score']``).
When the best score is below ``SCENARIO_GOOD`` the next ``ROBUST_STARTS`` nearest library
entries make a second round (``SCENARIO_ROUNDS``), and the better-scored plan of the two is
kept. It costs about 0.4 s of CPU a goal (median 0.55 s against 0.15 s for 12 held-out
``one_obstacle`` goals). When the robust stage finds nothing, the plain stage chooses the same
way (:func:`_plain_choice`): its ``ROBUST_STARTS`` library starts are refined until
``SCENARIO_CANDIDATES`` converge, and the best-scored of the ``2 * SCENARIO_SCORED`` closest
converged ones (not simply the closest) becomes the plan and the continuation's start (on
64 held-out ``one_obstacle`` goals the plain candidates of one goal scored 0.12-0.50, and
the closest 0.12). ``scenarios=0`` restores the first converged candidate
and the closest plain one.

Design search
-------------
Even the best-scored start can be fragile: for held-out ``two_obstacles`` goals the plans of
the stages above scored 0.00-0.19 on 32 fresh perturbed arms, and a CMA-ES over the design
alone (its command re-polished on the nominal model for every candidate, the candidates
ranked by :func:`scenario_scores`) found designs scoring 0.75-0.94 on the same 32 arms (it
never saw them) for two of six such goals within about 5 s, and nothing better for the goals at
the end of the tendon range. So a plan whose score is below ``SCENARIO_GOOD`` gets
``design_search_s`` (``DESIGN_SEARCH_S``, 6 s, within the time limit) of CMA-ES
(``DESIGN_SEARCH_POP`` designs a generation, initial step ``DESIGN_SEARCH_SIGMA`` of the
half-range, started at its design), stopping at a perfect score; the best-scored candidate
replaces the plan (``method`` ``design-search``) only if it scores higher and is feasible with
the same clearance. Robust goals never pay for it; fragile ones take up to about 6 s more.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import cma
import numpy as np

from origami_ros.envs.randomisation import TRUE_STIFFNESS_RANGE, perturbed_arm_model
from origami_ros.envs.tasks import TaskSpec, load_task
from origami_ros.model import ForwardModel
from origami_ros.model.sensitivity import tip_jacobian
from origami_ros.model.solver import STALL

from .library import DesignLibrary, load_library
from .search import TARGET_MM, GoalSearch
from .tendon_paths import pad_paths, simulate_paths, waypoint_path

# Robust planning (module docstring, "Robust plans"): the goal is reached with every tendon
# below (1 - FORCE_MARGIN) of the force limit, and the path keeps CLEARANCE_MARGIN_MM beyond
# the 1 mm collision clearance (the command guard's shield keeps 0.5 mm; a perturbed arm
# strays further). 0 / 0 gives plain plans.
FORCE_MARGIN = 0.2
CLEARANCE_MARGIN_MM = 1.0
PLAIN_CLEARANCE_MM = 0.5  # the plain stages' path margin: the command guard's shield margin
ROBUST_TIME_SHARE = 0.5   # share of the time limit the robust stage may use before the fallback
ROBUST_STARTS = 16        # library entries the robust stage refines (at least n_starts)
ROBUST_ITER = 40          # its Levenberg-Marquardt iterations (the weaker motors converge slower)
CONTINUATION_STEP = 0.05  # force-margin step of the continuation from the plain plan
# Scenario scoring of the robust candidates (module docstring, "Scenario-robust choice"): each
# candidate is tried on SCENARIOS arms whose stiffness is off its design by up to
# SCENARIO_REL (relative) and SCENARIO_ABS (absolute), the training randomisation's sizes; its
# score is the share of them on which the tendon commands alone reach the goal within
# SCENARIO_TOL_MM, SCENARIO_CLEARANCE_MM beyond the collision clearance (the shield's margin),
# after SCENARIO_ITER Gauss-Newton steps on D. The SCENARIO_CANDIDATES best-scored are
# polished in score order. SCENARIOS = 0: the first converged candidate (the older planner).
SCENARIOS = 8
SCENARIO_REL = 0.10
SCENARIO_ABS = 0.05
SCENARIO_TOL_MM = 2.0
SCENARIO_CLEARANCE_MM = 0.5
SCENARIO_ITER = 5
SCENARIO_CANDIDATES = 3
SCENARIO_SCORED = 6       # the converged candidates closest to the goal that are scored
SCENARIO_GOOD = 0.75      # a best score below this tries the next-nearest starts, ...
SCENARIO_ROUNDS = 2       # ... up to this many rounds of ROBUST_STARTS starts in all
DESIGN_SEARCH_S = 6.0     # a plan scored below SCENARIO_GOOD: CMA-ES on its design, this long
DESIGN_SEARCH_SIGMA = 0.3  # its initial step, in the design range scaled to [-1, 1]
DESIGN_SEARCH_POP = 12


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
        feasible: final distance < success radius and the path more than the plain stages'
            clearance (``plain_clearance_mm``) clear of every obstacle at every step.
        closest_tip: (3,) the closest collision-free tip found (for an infeasible goal the
            closest reachable point the search saw; equals ``final_tip`` when feasible).
        solve_s: wall-clock planning time, s.
        method: how the plan was found (``robust``, ``robust-waypoint``, ``design-search``,
            ``library``,
            ``waypoint``, ``cma``, or ``none``).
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

    @property
    def rated_robust(self) -> bool:
        """Whether the planner rates the goal robust: feasible, score >= ``SCENARIO_GOOD``.

        The scenario score (:func:`scenario_scores`: the share of perturbed arms, stiffness off
        the design by the training randomisation's ±10 % and ±0.05, on which the commands alone
        still reach the goal) is known before the arm moves, so a goal rated fragile can be
        announced as one a real arm may miss (``policy_node`` warns; on 62 held-out
        ``two_obstacles`` goals × 4 arms at ±0.05, 12 of the 15 misses were on the 10 goals
        rated fragile). A plan without a score (``scenarios=0``) is not rated robust.
        """
        score = self.stats.get('scenario_score')
        return bool(self.feasible and score is not None and score >= SCENARIO_GOOD)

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


def plan_reach(goal_mm, task: str | TaskSpec, n_modules: int = 5, seed: int = 0,
               time_limit_s: float = 10.0, *, model: ForwardModel | None = None,
               library: DesignLibrary | None = None, n_starts: int = 6,
               robust_library: DesignLibrary | None = None,
               force_margin: float = FORCE_MARGIN,
               clearance_margin_mm: float = CLEARANCE_MARGIN_MM,
               scenarios: int = SCENARIOS,
               plain_clearance_mm: float = PLAIN_CLEARANCE_MM,
               design_search_s: float = DESIGN_SEARCH_S) -> ReachPlan:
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
        robust_library: warm starts of the robust stage (default: the shipped robust library
            of the task, else ``library``).
        force_margin: robust stage: the goal is reached with every tendon's tension below
            ``(1 - force_margin)`` of the force limit (fraction in [0, 1); 0 and a zero
            ``clearance_margin_mm``: no robust stage, the plain plan).
        clearance_margin_mm: robust stage: the path keeps more than this beyond the 1 mm
            collision clearance at every step, mm.
        plain_clearance_mm: the plain stages (1-4): every step of the path keeps more than
            this beyond the collision clearance, mm (default ``PLAIN_CLEARANCE_MM``, the
            guard's shield margin; module docstring).
        design_search_s: a plan whose scenario score is below ``SCENARIO_GOOD``: seconds of
            CMA-ES on its design for a better-scored one (module docstring, "Design search";
            within the time limit; 0: none).
        scenarios: robust stage: perturbed arms each converged candidate is scored on
            (:func:`scenario_scores`; module docstring, "Scenario-robust choice"); 0: the
            first converged candidate.

    Returns:
        The :class:`ReachPlan`; ``feasible`` False (with ``closest_tip``) when none was found.
        ``stats['robust']`` says whether the robust stage gave the plan, ``stats
        ['force_margin']`` is ``1 - max tension / force limit`` at its final equilibrium.

    Raises:
        ValueError: the goal is not three finite numbers, the task is unknown, or the time
            limit or a margin is out of range.
    """
    t0 = time.perf_counter()
    goal = check_goal(goal_mm)
    spec = task if isinstance(task, TaskSpec) else load_task(task, n_modules=n_modules)
    if not (np.isfinite(time_limit_s) and time_limit_s > 0):
        raise ValueError(f'time_limit_s must be a positive number of seconds, '
                         f'got {time_limit_s!r}')
    if not (np.isfinite(force_margin) and 0.0 <= force_margin < 1.0):
        raise ValueError(f'force_margin must be in [0, 1), got {force_margin!r}')
    if int(scenarios) != scenarios or scenarios < 0:
        raise ValueError(f'scenarios must be a whole number >= 0, got {scenarios!r}')
    if not (np.isfinite(clearance_margin_mm) and clearance_margin_mm >= 0.0):
        raise ValueError(f'clearance_margin_mm must be >= 0 mm, got {clearance_margin_mm!r}')
    if not (np.isfinite(design_search_s) and design_search_s >= 0.0):
        raise ValueError(f'design_search_s must be >= 0 s, got {design_search_s!r}')
    if not (np.isfinite(plain_clearance_mm) and plain_clearance_mm >= 0.0):
        raise ValueError(f'plain_clearance_mm must be >= 0 mm, got {plain_clearance_mm!r}')
    model = model or ForwardModel(n_modules=spec.n_modules)
    if library is None:
        library = load_library(spec.name, spec.n_modules)
    if robust_library is None:
        robust_library = load_library(spec.name, spec.n_modules, robust=True) or library
    stage_tried = []
    if (force_margin > 0.0 or clearance_margin_mm > 0.0) and robust_library is not None \
            and len(robust_library):
        stage_tried.append('robust')
        robust = _robust_search(goal, spec, model, robust_library, n_starts,
                                t0 + ROBUST_TIME_SHARE * float(time_limit_s), force_margin,
                                clearance_margin_mm, seed=seed, scenarios=scenarios)
        if robust is not None:
            return _finish(robust, spec, goal, t0, stage_tried, seed, scenarios, design_search_s,
                           t0 + float(time_limit_s))
    search = GoalSearch(goal, spec, model, t0 + float(time_limit_s), plain_clearance_mm)
    robust_wanted = force_margin > 0.0 or clearance_margin_mm > 0.0
    if library is not None and len(library):
        idx = library.nearest(goal, max(n_starts, ROBUST_STARTS) if scenarios > 0 else n_starts)
        stage_tried.append('library')
        search.need = SCENARIO_CANDIDATES if scenarios > 0 else 1
        S, D, dist = search.refine(library.stiffness[idx], library.displacement[idx], 'library')
        search.need = 1
        if scenarios > 0:
            _plain_choice(search, S, D, dist, seed, scenarios)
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
    if robust_wanted and search.best is not None and search.time_left() > 0:
        stage_tried.append('continuation')
        robust = _continuation(goal, spec, model, search, t0 + float(time_limit_s),
                               max(force_margin, CONTINUATION_STEP), clearance_margin_mm)
        if robust is not None:
            robust.n_sims += search.n_sims
            return _finish(robust, spec, goal, t0, stage_tried, seed, scenarios, design_search_s,
                           t0 + float(time_limit_s))
    return _finish(search, spec, goal, t0, stage_tried, seed, scenarios, design_search_s,
                   t0 + float(time_limit_s))


def _force_margin(model: ForwardModel, S: np.ndarray, path: np.ndarray) -> float:
    """``1 - max tension / force limit`` at the end of ``path`` (K, 3) for design ``S``.

    0 when a tendon stalls there (its tension is the force limit).
    """
    eq, _, _ = simulate_paths(model, S[None], path[None])
    if np.any(eq.mode[0] == STALL):
        return 0.0
    return float(1.0 - eq.tendon_tension[0].max() / model.params.force_limit)


def _weak_model(model: ForwardModel, margin: float) -> ForwardModel:
    """``model`` with the force limit lowered to ``(1 - margin)`` of its own."""
    p = model.params
    return ForwardModel(n_modules=model.n,
                        params=replace(p, force_limit=p.force_limit * (1.0 - margin)))


def _polish(goal, spec: TaskSpec, model: ForwardModel, weak: ForwardModel, best,
            deadline: float, clearance_mm: float) -> GoalSearch | None:
    """A plan found on the weaker motors, commanded on the real ones (module docstring).

    The command becomes what the weaker motors achieved (every tendon taut there, tension <=
    the weaker force limit), then ``D`` alone is polished on ``model``.

    Returns:
        The search on ``model`` holding the plan, with ``force_margin`` set; None when the
        polished plan is not feasible or a tendon stalls at its end.
    """
    _, S_w, path_w, _, _, _ = best
    eq_w, _, _ = simulate_paths(weak, S_w[None], path_w[None])
    d_a = np.asarray(eq_w.tendon_displacement)
    ns = GoalSearch(goal, spec, model, max(deadline, time.perf_counter() + 0.5), clearance_mm)
    ns.refine(S_w[None], d_a, 'robust', free_s=False)
    if not ns.done():
        ns.waypoints(S_w[None], d_a, 'robust-waypoint')
    if ns.best is None:
        return None
    margin = _force_margin(model, ns.best[1], ns.best[2])
    if margin <= 0.0:          # the polish pulled a tendon into stall: not robust
        return None
    ns.force_margin = margin
    return ns


def scenario_scores(model: ForwardModel, S: np.ndarray, D: np.ndarray, goal: np.ndarray,
                    spec: TaskSpec, seed: int, n: int = SCENARIOS, rel: float = SCENARIO_REL,
                    abs_: float = SCENARIO_ABS, tol_mm: float = SCENARIO_TOL_MM,
                    clearance_mm: float = SCENARIO_CLEARANCE_MM,
                    iters: int = SCENARIO_ITER) -> np.ndarray:
    """Share of ``n`` perturbed arms per design on which the commands alone reach the goal.

    Every design ``S[c]`` meets the same ``n`` relative and absolute errors (seeded); on each
    perturbed arm, ``D[c]`` is corrected by ``iters`` Gauss-Newton steps on the tip error
    (the exact tip Jacobian of each perturbed arm's equilibrium; straight quasi-static paths
    from ``D = 0``, all arms in one batched simulation), and the arm counts when some iterate
    is within ``tol_mm`` of the goal with its path ``clearance_mm`` beyond the collision
    clearance.

    Args:
        model: the nominal model (real force limit; the perturbed stiffness may leave the
            design range).
        S: (C, 3N) designs.
        D: (C, 3) their commands, mm.
        goal: (3,) mm.
        spec: the task (obstacles).
        seed: seed of the errors.
        n: perturbed arms per design (``SCENARIOS``).
        rel: relative stiffness error half-width (``SCENARIO_REL``).
        abs_: absolute stiffness error half-width (``SCENARIO_ABS``).
        tol_mm: reach tolerance, mm (``SCENARIO_TOL_MM``).
        clearance_mm: path margin beyond the collision clearance, mm
            (``SCENARIO_CLEARANCE_MM``).
        iters: Gauss-Newton steps (``SCENARIO_ITER``).

    Returns:
        (C,) scores in [0, 1].
    """
    S = np.atleast_2d(np.asarray(S, dtype=np.float64))
    D = np.atleast_2d(np.asarray(D, dtype=np.float64))
    C, nS = S.shape
    p = model.params
    rng = np.random.default_rng(seed)
    err_rel = rng.uniform(-rel, rel, (n, nS))
    err_abs = rng.uniform(-abs_, abs_, (n, nS))
    St = np.clip((S[:, None] * (1.0 + err_rel[None]) + err_abs[None]).reshape(C * n, nS),
                 *TRUE_STIFFNESS_RANGE)
    wide = perturbed_arm_model(model)
    Dk = np.repeat(D, n, axis=0)

    def sim(Dx):
        return simulate_paths(wide, St, pad_paths([waypoint_path(d) for d in Dx]),
                              spec.obstacles, p.clearance)

    eq, mc, conv = sim(Dk)
    tip = eq.tip_position
    dist = np.linalg.norm(tip - goal, axis=1)
    ok = (dist < tol_mm) & (mc > clearance_mm) & conv
    for _ in range(iters):
        if ok.all():
            break
        J = np.zeros((C * n, 3, 3))
        for a in np.nonzero(~ok & conv)[0]:
            try:
                J[a] = tip_jacobian(wide, eq[a])[:, -3:]
            except ValueError:          # no Jacobian at this equilibrium: that arm stays
                pass
        r = goal - tip
        JtJ = np.swapaxes(J, 1, 2) @ J + 1e-3 * np.eye(3)
        step = np.linalg.solve(JtJ, (np.swapaxes(J, 1, 2) @ r[:, :, None]))[:, :, 0]
        big = np.abs(step).max(axis=1, keepdims=True)
        step *= np.minimum(1.0, 10.0 / np.maximum(big, 1e-12))   # at most 10 mm a tendon
        Dk = np.where(ok[:, None], Dk, np.clip(Dk + step, 0.0, p.d_max))
        eq, mc, conv = sim(Dk)
        tip = eq.tip_position
        dist = np.linalg.norm(tip - goal, axis=1)
        ok |= (dist < tol_mm) & (mc > clearance_mm) & conv
    return ok.reshape(C, n).mean(axis=1)


def _robust_search(goal, spec: TaskSpec, model: ForwardModel, library: DesignLibrary,
                   n_starts: int, deadline: float, force_margin: float, clearance_mm: float,
                   seed: int = 0, scenarios: int = SCENARIOS) -> GoalSearch | None:
    """Robust stage from the library (module docstring, "Robust plans"); None: none found.

    With ``scenarios`` > 0 the starts are refined until ``SCENARIO_CANDIDATES`` of them are
    within ``TARGET_MM``, the converged candidates are polished in the order of their
    :func:`scenario_scores`, and a best score below ``SCENARIO_GOOD`` tries the next-nearest
    starts (module docstring, "Scenario-robust choice").

    Returns:
        The search on ``model`` whose ``best`` is the robust plan: no tendon stalled at its
        end, every step ``clearance_mm`` beyond the collision clearance.
    """
    weak = _weak_model(model, force_margin)
    n_first = max(n_starts, ROBUST_STARTS)
    ranked = library.nearest(goal, n_first * (1 + (SCENARIO_ROUNDS - 1) * (scenarios > 0)))

    def round_of(idx):
        ws = GoalSearch(goal, spec, weak, deadline, clearance_mm)
        ws.need = SCENARIO_CANDIDATES if scenarios > 0 else 1
        S0 = library.stiffness[idx]
        # start from what the weaker motors achieve (a stalled tendon's command pulled back to
        # its achieved displacement, where its displacement moves the tip again)
        eq0, _, _ = simulate_paths(weak, S0, pad_paths([waypoint_path(d)
                                                       for d in library.displacement[idx]]))
        S, D, dist = ws.refine(S0, np.asarray(eq0.tendon_displacement), 'robust',
                               max_iter=ROBUST_ITER)
        ws.need = 1
        return ws, S, D, dist

    ws, S, D, dist = round_of(ranked[:n_first])
    if scenarios > 0:
        chosen = _scenario_choice(goal, spec, model, weak, ws, S, D, dist, deadline,
                                  clearance_mm, seed, scenarios)
        # a fragile best: the next-nearest starts, the better-scored plan of the two rounds
        for r in range(1, SCENARIO_ROUNDS):
            if (chosen is not None and chosen.scenario_score >= SCENARIO_GOOD) or \
                    time.perf_counter() > deadline or len(ranked) <= r * n_first:
                break
            more = round_of(ranked[r * n_first:(r + 1) * n_first])
            other = _scenario_choice(goal, spec, model, weak, *more, deadline, clearance_mm,
                                     seed, scenarios)
            if other is not None and (chosen is None
                                      or other.scenario_score > chosen.scenario_score):
                other.n_sims += ws.n_sims
                chosen = other
        if chosen is not None:
            return chosen
    if not ws.done() and ws.time_left() > 0:
        order = np.argsort(dist)[:3]
        ws.waypoints(S[order], D[order], 'robust-waypoint')
    if ws.best is None:
        return None
    return _polish(goal, spec, model, weak, ws.best, deadline, clearance_mm)


def _scenario_choice(goal, spec, model, weak, ws: GoalSearch, S, D, dist, deadline: float,
                     clearance_mm: float, seed: int, scenarios: int) -> GoalSearch | None:
    """The best-scored converged robust candidate that polishes (None: none does)."""
    cand = np.nonzero(np.isfinite(dist) & (dist < spec.success_mm))[0]
    if cand.size == 0 or time.perf_counter() > deadline:
        return None
    eq, mc, conv = simulate_paths(weak, S[cand], pad_paths([waypoint_path(d) for d in D[cand]]),
                                  spec.obstacles, model.params.clearance)
    keep = conv & (mc > clearance_mm)
    cand = cand[keep]
    if cand.size == 0:
        return None
    D_a = np.asarray(eq.tendon_displacement)[keep]
    near = np.argsort(dist[cand], kind='stable')[:SCENARIO_SCORED]   # the closest few
    cand, D_a = cand[near], D_a[near]
    score = scenario_scores(model, S[cand], D_a, goal, spec, seed, n=scenarios)
    order = np.lexsort((dist[cand], -score))[:SCENARIO_CANDIDATES]
    for o in order:
        i = cand[o]
        best = (dist[i], S[i].copy(), waypoint_path(D[i]), None, None, 'robust')
        ns = _polish(goal, spec, model, weak, best, deadline, clearance_mm)
        if ns is not None:
            ns.scenario_score = float(score[o])
            ns.n_sims += ws.n_sims
            return ns
    return None


def _plain_choice(search: GoalSearch, S, D, dist, seed: int, scenarios: int) -> None:
    """Make the best-scored converged plain candidate the search's plan (module docstring).

    The candidates are the refined library starts within ``TARGET_MM`` of the goal (all
    within the success radius if none is) whose straight paths are collision-free; the
    ``2 * SCENARIO_SCORED`` closest are scored with :func:`scenario_scores` and the best score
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
    paths = [waypoint_path(d) for d in D[cand]]
    eq, mc, conv = simulate_paths(model, S[cand], pad_paths(paths), spec.obstacles,
                                  model.params.clearance)
    keep = conv & (mc > search.min_clearance_mm)
    if not keep.any():
        return
    cand, mc, tips = cand[keep], mc[keep], eq.tip_position[keep]
    near = np.argsort(dist[cand], kind='stable')[:2 * SCENARIO_SCORED]
    score = scenario_scores(model, S[cand[near]], D[cand[near]], search.goal, spec, seed,
                            n=scenarios)
    o = near[np.lexsort((dist[cand[near]], -score))[0]]
    i = cand[o]
    search.best = (float(dist[i]), S[i].copy(), waypoint_path(D[i]), tips[o].copy(),
                   float(mc[o]), 'library')
    search.scenario_score = float(score.max())


def _continuation(goal, spec: TaskSpec, model: ForwardModel, plain: GoalSearch, deadline: float,
                  force_margin: float, clearance_mm: float) -> GoalSearch | None:
    """Robust stage from the plain plan: the force margin raised in steps (module docstring).

    Each step re-solves the previous step's design on motors ``CONTINUATION_STEP`` weaker
    (straight paths; the clearance kept above ``clearance_mm`` or, if smaller, the previous
    plan's) and polishes it on ``model``.

    Returns:
        The search of the largest margin reached (``force_margin`` set), or None.
    """
    _, S, path, _, mc, _ = plain.best
    D = path[-1]
    out = None
    steps = np.arange(1, int(np.ceil(force_margin / CONTINUATION_STEP - 1e-9)) + 1)
    for k in steps:
        if time.perf_counter() > deadline:
            break
        m = min(force_margin, k * CONTINUATION_STEP)
        weak = _weak_model(model, m)
        # a plain plan closer to a wall than clearance_mm: never closer than it (a plan that
        # gains force margin by passing closer to a wall meets the command guard's shield)
        clear = min(clearance_mm, 0.999 * max(mc, 0.0))
        ws = GoalSearch(goal, spec, weak, deadline, clear)
        eq0, _, _ = simulate_paths(weak, S[None], waypoint_path(D)[None])
        ws.refine(S[None], np.asarray(eq0.tendon_displacement), 'robust', max_iter=20)
        if ws.best is None:
            break
        polished = _polish(goal, spec, model, weak, ws.best, deadline, clear)
        if polished is None:
            break
        out = polished
        _, S, path, _, mc, _ = ws.best
        D = path[-1]
    return out


def _finish(search: GoalSearch, spec: TaskSpec, goal, t0: float, stages, seed: int,
            scenarios: int, budget_s: float, deadline: float) -> ReachPlan:
    """The plan of ``search``, after the design search when its score is low (module docstring)."""
    if search.best is not None and scenarios > 0 and budget_s > 0.0 \
            and time.perf_counter() < deadline:
        if _design_search(search, seed, scenarios, budget_s, deadline):
            stages = [*stages, 'design-search']
    return _result(search, spec, goal, t0, stages)


def _design_search(search: GoalSearch, seed: int, scenarios: int, budget_s: float,
                   deadline: float) -> bool:
    """CMA-ES on the design of a fragile plan for a better scenario score (module docstring).

    Each candidate design keeps the plan's final command as the start of a Levenberg-Marquardt
    polish of ``D`` alone on the nominal model (straight path, the search's clearance); the
    candidates within ``SCENARIO_TOL_MM`` are scored with :func:`scenario_scores` (the others are
    ranked by their distance), and the best-scored one replaces the plan if it scores higher.

    Returns:
        True when the plan was replaced.
    """
    _, S0, path0, _, _, _ = search.best
    spec, model, goal = search.task, search.model, search.goal
    D0 = path0[-1]
    if search.scenario_score is None:
        search.scenario_score = float(scenario_scores(model, S0[None], D0[None], goal, spec,
                                                      seed, n=scenarios)[0])
    if search.scenario_score >= SCENARIO_GOOD:
        return False
    end = min(deadline, time.perf_counter() + budget_s)
    p = model.params
    mid, half = 0.5 * (p.s_min + p.s_max), 0.5 * (p.s_max - p.s_min)
    x0 = (S0 - mid) / half
    es = cma.CMAEvolutionStrategy(np.zeros(model.n_stiffness), DESIGN_SEARCH_SIGMA,
                                  {'popsize': DESIGN_SEARCH_POP, 'seed': seed + 1,
                                   'verbose': -9, 'bounds': [-1.0, 1.0]})
    best = None                                    # (score, S, D)
    while time.perf_counter() < end and not es.stop():
        X = np.asarray(es.ask())
        S = np.clip(mid + half * np.clip(x0 + X, -1.0, 1.0), p.s_min, p.s_max)
        ws = GoalSearch(goal, spec, model, end, search.min_clearance_mm)
        ws.need = len(S)                           # polish every candidate
        S_r, D_r, dist = ws.refine(S, np.repeat(D0[None], len(S), axis=0), 'design-search',
                                   free_s=False)
        search.n_sims += ws.n_sims
        ok = np.isfinite(dist) & (dist < SCENARIO_TOL_MM)
        score = np.full(len(S), -1.0)
        if ok.any():
            score[ok] = scenario_scores(model, S_r[ok], D_r[ok], goal, spec, seed, n=scenarios)
        es.tell(list(X), list(-score + np.where(ok, 0.0, np.minimum(np.nan_to_num(
            dist, nan=100.0, posinf=100.0), 100.0) / 100.0)))
        i = int(np.argmax(score))
        if ok[i] and (best is None or score[i] > best[0]):
            best = (float(score[i]), S_r[i].copy(), D_r[i].copy())
            if best[0] >= 1.0:
                break
    if best is None or best[0] <= search.scenario_score:
        return False
    path = waypoint_path(best[2])
    eq, mc, conv = simulate_paths(model, best[1][None], path[None], spec.obstacles,
                                  p.clearance)
    d = float(np.linalg.norm(eq.tip_position[0] - goal))
    if not (conv[0] and mc[0] > search.min_clearance_mm and d < spec.success_mm):
        return False
    search.best = (d, best[1], path, eq.tip_position[0].copy(), float(mc[0]), 'design-search')
    search.scenario_score = best[0]
    search.force_margin = None
    return True


def _result(search: GoalSearch, spec: TaskSpec, goal, t0: float, stages) -> ReachPlan:
    n = search.model.n_stiffness
    stats = {'simulated_paths': search.n_sims, 'stages': stages,
             'robust': search.force_margin is not None,
             'scenario_score': search.scenario_score}
    if search.best is not None:
        dist, S, path, tip, mc, method = search.best
        stats['force_margin'] = (search.force_margin if search.force_margin is not None
                                 else _force_margin(search.model, S, path))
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
