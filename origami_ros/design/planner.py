"""Inverse design: a stiffness and a tendon path that reach a goal (pure logic, no rclpy).

This module orchestrates the stages; each stage is its own module (:mod:`.search`: refinement,
waypoints and CMA-ES of one goal; :mod:`.robust`: the robust stage and the continuation;
:mod:`.scenarios`: scenario scores and the choices made with them; :mod:`.design_search`;
:mod:`.polish`) and every number they use is in ``config/planner.yaml``
(:mod:`.settings`; the lower-case names below are its keys).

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
   and its best candidate is refined as in 2. When the earlier stages' closest
   collision-free tip came within ``cma_local_mm`` of the goal, CMA-ES starts at that
   candidate with the small step ``cma_local_sigma`` (a local search around it) instead of
   the middle of the range with step 0.5. It ends early once it has converged without a
   plan (every step below ``cma_tolx`` of the scaled range and the closest collision-free tip
   unchanged for ``cma_patience`` generations).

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
   have the margin), from the ``robust_starts`` nearest entries of the robust library
   (:func:`~origami_ros.design.library.load_library` ``robust=True``, built on the weaker
   motors), paths ``clearance_margin_mm`` clear. The plan found is then commanded on the real
   model as what the weaker motors *achieved* (a stalled tendon's command pulled back to its
   achieved displacement: the same chords, now with every tendon taut below the margin), and
   ``D`` alone is polished by Levenberg-Marquardt on the real model. A plan whose polish
   stalls a tendon is not robust.
6. **Continuation**, after 1-4 when 5 found nothing within ``robust_time_share`` of the time
   limit: the plain plan of 1-4, re-solved on motors weaker in steps of
   ``continuation_step``, each step polished as in 5; the largest margin reached is
   returned, else the plain plan.

Scenario-robust choice
----------------------
The robust stage's starts converge to many designs that reach the goal, and they are not
equally robust: on perturbed arms (stiffness off the design by the training randomisation's
±10 % and ±0.05) the share on which the tendon commands alone still reach the goal ranged from
0.44 to 1.00 among the candidates for one held-out ``one_obstacle`` goal (the first converged
one, the older choice, scored 0.44). So the robust stage refines until ``scenario_candidates``
starts are within ``TARGET_MM`` (or its iterations or time run out), scores the
``scenario_scored`` closest converged candidates with :func:`.scenario_scores` (``scenarios``
seeded perturbed arms, a few Gauss-Newton steps on ``D`` each, all in one batch) and polishes
them best score first; the first that polishes is the plan (``stats['scenario_score']``).
When the best score is below ``scenario_good`` the next ``robust_starts`` nearest library
entries make a second round (``scenario_rounds``), and the better-scored plan of the two is
kept. It costs about 0.4 s of CPU a goal (median 0.55 s against 0.15 s for 12 held-out
``one_obstacle`` goals). When the robust stage finds nothing, the plain stage chooses the same
way (:func:`.plain_choice`): its ``robust_starts`` library starts are refined until
``scenario_candidates`` converge, and the best-scored of the ``2 * scenario_scored`` closest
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
the end of the tendon range. So a plan whose score is below ``scenario_good`` gets
``design_search_s`` (6 s, within the time limit) of CMA-ES
(``design_search_pop`` designs a generation, initial step ``design_search_sigma`` of the
half-range, started at its design), stopping at a perfect score or after
``design_search_patience`` generations in a row without a better score; the best-scored candidate
replaces the plan (``method`` ``design-search``) only if it scores higher and is feasible with
the same clearance. Robust goals never pay for it; fragile ones take up to about 6 s more.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from origami_ros.envs.tasks import TaskSpec, load_task
from origami_ros.model import ForwardModel

from .design_search import design_search
from .library import DesignLibrary, load_library
from .plan import ReachPlan, check_goal, plan_result
from .robust import continuation, robust_search
from .scenarios import plain_choice, scenario_scores
from .search import GoalSearch, cma_start
from .settings import SETTINGS

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ['PLAIN_CLEARANCE_MM', 'SCENARIO_GOOD', 'ReachPlan', 'check_goal', 'plan_reach',
           'scenario_scores']

# the shipped settings under the names other modules and tests use (config/planner.yaml)
PLAIN_CLEARANCE_MM = SETTINGS.plain_clearance_mm
SCENARIO_GOOD = SETTINGS.scenario_good


def plan_reach(goal_mm: ArrayLike, task: str | TaskSpec, n_modules: int = 5, seed: int = 0,
               time_limit_s: float = SETTINGS.time_limit_s, *, model: ForwardModel | None = None,
               library: DesignLibrary | None = None, n_starts: int = SETTINGS.n_starts,
               robust_library: DesignLibrary | None = None,
               force_margin: float = SETTINGS.force_margin,
               clearance_margin_mm: float = SETTINGS.clearance_margin_mm,
               scenarios: int = SETTINGS.scenarios,
               plain_clearance_mm: float = SETTINGS.plain_clearance_mm,
               design_search_s: float = SETTINGS.design_search_s) -> ReachPlan:
    """A stiffness and a collision-free quasi-static tendon path that reach ``goal_mm``.

    Defaults: ``config/planner.yaml`` (the stages: module docstring).

    Args:
        goal_mm: (3,) goal in the world frame, mm.
        task: task name or ``TaskSpec``; its obstacles are avoided along the whole path.
        n_modules: number of modules N.
        seed: seed of the global (CMA-ES) fallback; the result is deterministic given it.
        time_limit_s: wall-clock budget, s; the best plan found so far is returned then.
        model: forward model (default: a new one with ``config/model.yaml``).
        library: warm-start library (default: the shipped one for the task, if any).
        n_starts: number of library entries refined in parallel.
        robust_library: the robust stage's (default: the task's shipped robust library).
        force_margin: robust stage: every tendon's tension below ``(1 - force_margin)`` of
            the force limit at the goal (in [0, 1); 0 and a zero ``clearance_margin_mm``: no
            robust stage, the plain plan).
        clearance_margin_mm: robust stage: path clearance beyond the collision clearance, mm.
        scenarios: perturbed arms a candidate is scored on (0: the first converged one).
        plain_clearance_mm: the plain stages' path margin beyond the collision clearance, mm.
        design_search_s: CMA-ES seconds on a fragile plan's design (0: none).

    Returns:
        The :class:`ReachPlan`; ``feasible`` False (with ``closest_tip``) when none was found.
        ``stats['robust']``: whether a robust stage gave the plan; ``stats['force_margin']``:
        ``1 - max tension / force limit`` at its end; ``stats['stage_s']``: seconds per stage.

    Raises:
        ValueError: the goal is not three finite numbers, the task is unknown, or the time
            limit or a margin is out of range.
    """
    t0 = time.perf_counter()
    goal = check_goal(goal_mm)
    spec = task if isinstance(task, TaskSpec) else load_task(task, n_modules=n_modules)
    _check_args(time_limit_s, force_margin, scenarios, clearance_margin_mm, design_search_s,
                plain_clearance_mm)
    model = model or ForwardModel(n_modules=spec.n_modules)
    if library is None:
        library = load_library(spec.name, spec.n_modules)
    if robust_library is None:
        robust_library = load_library(spec.name, spec.n_modules, robust=True) or library
    deadline = t0 + float(time_limit_s)
    clock = _StageClock()
    robust_wanted = force_margin > 0.0 or clearance_margin_mm > 0.0

    def finish(search: GoalSearch) -> ReachPlan:
        return _finish(search, t0, deadline, clock, seed, scenarios, design_search_s)

    if robust_wanted and robust_library is not None and len(robust_library):
        with clock('robust'):
            robust = robust_search(goal, spec, model, robust_library, n_starts,
                                   t0 + SETTINGS.robust_time_share * float(time_limit_s),
                                   force_margin, clearance_margin_mm, seed=seed,
                                   scenarios=scenarios)
        if robust is not None:
            return finish(robust)
    search = GoalSearch(goal, spec, model, deadline, plain_clearance_mm)
    _plain_stages(search, library, n_starts, seed, scenarios, clock)
    if robust_wanted and search.best is not None and search.time_left() > 0:
        with clock('continuation'):
            robust = continuation(goal, spec, model, search, deadline,
                                  max(force_margin, SETTINGS.continuation_step),
                                  clearance_margin_mm)
        if robust is not None:
            robust.n_sims += search.n_sims
            return finish(robust)
    return finish(search)


def _finish(search: GoalSearch, t0: float, deadline: float, clock: _StageClock, seed: int,
            scenarios: int, design_search_s: float) -> ReachPlan:
    """The plan of ``search``, after the design search when its score is low."""
    if search.best is not None and scenarios > 0 and design_search_s > 0.0 \
            and time.perf_counter() < deadline:
        with clock('design-search'):
            if design_search(search, seed, scenarios, design_search_s, deadline, SETTINGS):
                clock.tried.append('design-search')
    plan = plan_result(search, search.task, search.goal, t0, clock.tried)
    plan.stats['stage_s'] = clock.seconds
    return plan


class _StageClock:
    """Seconds per planner stage (``seconds``) and the stages tried in order (``tried``)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self.tried: list[str] = []
        self._name = None
        self._t = 0.0

    def __call__(self, name: str) -> _StageClock:
        self._name = name
        if name != 'design-search':       # the design search is listed only when it replaced
            self.tried.append(name)
        return self

    def __enter__(self) -> _StageClock:
        self._t = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        dt = time.perf_counter() - self._t
        self.seconds[self._name] = round(self.seconds.get(self._name, 0.0) + dt, 4)


def _plain_stages(search: GoalSearch, library: DesignLibrary | None, n_starts: int, seed: int,
                  scenarios: int, clock: _StageClock) -> None:
    """Stages 1-4 (module docstring): library starts, waypoints, CMA-ES, on ``search``."""
    if library is not None and len(library):
        with clock('library'):
            idx = library.nearest(search.goal, max(n_starts, SETTINGS.robust_starts)
                                  if scenarios > 0 else n_starts)
            search.need = SETTINGS.scenario_candidates if scenarios > 0 else 1
            S, D, dist = search.refine(library.stiffness[idx], library.displacement[idx],
                                       'library')
            search.need = 1
            if scenarios > 0:
                plain_choice(search, S, D, dist, seed, scenarios)
        if not search.done() and search.time_left() > 0:
            # colliding or stalled candidates: other paths to the refined displacements
            with clock('waypoint'):
                order = np.argsort(dist)[:3]
                search.waypoints(S[order], D[order])
    if search.best is None and search.time_left() > 0:
        with clock('cma'):
            start = search.cma(seed, tolx=SETTINGS.cma_tolx, patience=SETTINGS.cma_patience,
                               **cma_start(search, SETTINGS))
            if start is not None and search.best is None and search.time_left() > 0:
                search.refine(start[0][None], start[1][None], 'cma')


def _check_args(time_limit_s: float, force_margin: float, scenarios: int,
                clearance_margin_mm: float, design_search_s: float,
                plain_clearance_mm: float) -> None:
    """``ValueError`` naming the first of :func:`plan_reach`'s settings that is out of range."""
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
