"""Episodes for planned goals: the any-goal policy in closed loop, or the plan's path open loop.

Both run the training environment's dynamics (:class:`origami_ros.envs.core.ReachCore`: the
straight arm at D = 0, steps of at most 5 mm, warm-started solves, a collision ends the
episode) for a batch of plans at once, one arm per plan, so 200 goals cost one batched solve a
step. No rclpy.
"""
from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from origami_ros.envs.arrival import held_within
from origami_ros.envs.core import ReachCore, guarded_actions
from origami_ros.envs.goals import GoalLibrary, plan_hint
from origami_ros.envs.scripted import scripted_episodes
from origami_ros.envs.tasks import TaskSpec, observation_size

from .planner import ReachPlan

if TYPE_CHECKING:
    from origami_ros.coopt.checkpoint import LoadedPolicy
    from origami_ros.envs.randomisation import Randomisation
    from origami_ros.guard.command_guard import CommandGuard
    from origami_ros.model import ForwardModel


def plans_library(plans: list[ReachPlan], task: str) -> GoalLibrary:
    """The plans as a goal library (goal, design, hint), in order."""
    return GoalLibrary(goal=np.array([p.goal_mm for p in plans]),
                       stiffness=np.array([p.stiffness for p in plans]),
                       hint=np.array([plan_hint(p.tendon_path) for p in plans]), task=task)


def _core_for(plans: list[ReachPlan], spec: TaskSpec, hint: bool,
              randomisation: Randomisation | None = None,
              seed: int = 0, true_arms: dict | None = None,
              model: ForwardModel | None = None) -> ReachCore:
    core = ReachCore(spec, len(plans), randomisation=randomisation, seed=seed, model=model)
    core.set_stiffness(np.array([p.stiffness for p in plans]))
    core.reset()
    if true_arms is not None:
        core.use_true_arms(**true_arms)
    core.goal[:] = np.array([p.goal_mm for p in plans])
    if hint:
        lib = plans_library(plans, spec.name)
        core.hint = lib.hint.copy()
        core.obs_size = observation_size(core.n) + lib.hint.shape[1]
    return core


def guarded(core: ReachCore, action_fn: Callable[[int], np.ndarray],
            guard: CommandGuard | None) -> Callable:
    """``action_fn`` with every proposed command passed through ``guard`` first.

    Args:
        core: the arms.
        action_fn: ``t -> actions (B, 3)`` in [-1, 1] (the policy).
        guard: a :class:`~origami_ros.guard.command_guard.CommandGuard`, or None (``action_fn``
            itself).

    Returns:
        ``t -> actions (B, 3)``: the guard's commands, as actions of the core.
    """
    if guard is None:
        return action_fn
    return lambda t: guarded_actions(core, action_fn(t), guard)


def _run(core: ReachCore, spec: TaskSpec, action_fn: Callable[[int], np.ndarray], n_steps: int,
         arrive_steps: int = 0) -> dict:
    """Step all arms; an arm that collided stays frozen (its episode ended).

    With ``arrive_steps`` > 0 an arm whose tip was within ``success_mm`` of its goal after that
    many consecutive steps has arrived and stays frozen too (:mod:`origami_ros.envs.arrival`).
    """
    B = core.B
    held = np.zeros(B, dtype=np.int64)
    arrived = np.zeros(B, dtype=bool)
    alive = np.ones(B, dtype=bool)
    collided = np.zeros(B, dtype=bool)
    commands = [core.d_cmd.copy()]
    tips = [core.eq.tip_position.copy()]
    final_tip = core.eq.tip_position.copy()
    steps = np.zeros(B, dtype=np.int64)
    for t in range(n_steps):
        a = action_fn(t)
        a[~alive] = 0.0
        _, term, _, info = core.step(a)
        steps[alive] += 1
        final_tip[alive] = info['tip_position'][alive]
        collided |= info['collision'] & alive
        alive &= ~info['collision']
        if arrive_steps > 0:
            d = np.linalg.norm(info['tip_position'] - core.goal, axis=1)
            held = np.where(alive, held_within(held, d, spec.success_mm), held)
            arrived |= alive & (held >= arrive_steps)
            alive &= ~arrived
        commands.append(core.d_cmd.copy())
        tips.append(core.eq.tip_position.copy())
    dist = np.linalg.norm(final_tip - core.goal, axis=1)
    return {'final_tip': final_tip, 'final_distance_mm': dist, 'collided': collided,
            'success': (dist < spec.success_mm) & ~collided, 'steps': steps,
            'arrived': arrived,
            'commands': np.stack(commands, axis=1), 'tips': np.stack(tips, axis=1),
            'core': core}


def run_policy(policy: LoadedPolicy, plans: list[ReachPlan], spec: TaskSpec,
               randomisation: Randomisation | None = None,
               seed: int = 0, guard: CommandGuard | None = None, arrive_steps: int = 0,
               true_arms: dict | None = None, model: ForwardModel | None = None) -> dict:
    """The deterministic any-goal policy on every plan's goal and design (closed loop).

    Args:
        policy: a :class:`~origami_ros.coopt.checkpoint.LoadedPolicy` of an any-goal checkpoint.
        plans: feasible plans (B).
        spec: the task.
        randomisation: per-episode model error (the arm differs from the design the policy
            sees, :mod:`origami_ros.envs.randomisation`), or None for the exact model.
        seed: seed of the randomisation draws.
        guard: a :class:`~origami_ros.guard.command_guard.CommandGuard` every command goes through
            (shield and corrector), or None: the policy alone.
        arrive_steps: end an arm's episode once its tip was within ``success_mm`` after this
            many consecutive steps (0: always ``max_steps``, the environment's episode).
        true_arms: the arms as they really are, per plan (``ReachCore.use_true_arms``: a true
            arm file run by a controller of another, :mod:`origami_ros.calibration.control`);
            replaces ``randomisation``.
        model: the controller's model (default the nominal).

    Returns:
        ``final_tip`` (B, 3) mm, ``final_distance_mm`` (B,), ``collided`` (B,), ``success`` (B,),
        ``steps`` (B,), ``arrived`` (B,), ``commands`` (B, T+1, 3) mm and ``tips`` (B, T+1, 3)
        mm (row 0 the start;
        an arm that collided keeps its last command), and ``core``: the
        :class:`~origami_ros.envs.core.ReachCore` the arms ran in (their true arms:
        :meth:`~origami_ros.envs.core.ReachCore.solve_true`).
    """
    core = _core_for(plans, spec, hint=True, randomisation=randomisation, seed=seed,
                     true_arms=true_arms, model=model)
    act = guarded(core, lambda t: policy.act(core.observation()), guard)
    return _run(core, spec, act, spec.max_steps, arrive_steps)


def run_open_loop(plans: list[ReachPlan], spec: TaskSpec,
                  randomisation: Randomisation | None = None,
                  seed: int = 0) -> dict:
    """Follow every plan's ``tendon_path`` (then hold its last row) for ``max_steps`` steps.

    Arguments and return value as :func:`run_policy`.
    """
    core = _core_for(plans, spec, hint=False, randomisation=randomisation, seed=seed)
    K = max(len(p.tendon_path) for p in plans)
    if K - 1 > spec.max_steps:
        raise ValueError(f'a tendon path has {K - 1} steps, more than the episode length '
                         f'{spec.max_steps}')
    rows = np.stack([np.concatenate([p.tendon_path, np.repeat(p.tendon_path[-1:], K, 0)])[:K]
                     for p in plans])

    def act(t: int):
        target = rows[:, min(t + 1, K - 1)]
        return (target - core.d_cmd) / spec.action_max_mm

    return _run(core, spec, act, spec.max_steps)


def library_demonstrations(core: ReachCore, library: GoalLibrary, n: int, seed: int
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Scripted any-goal episodes for a behaviour-cloning start of the policy.

    ``n`` entries of ``library`` (drawn with ``seed``) run on the arms of ``core`` (a core of
    ``n`` arms, with the training randomisation if any): goal, design and hint in the
    observation, and the action that follows the plan (straight to the hint's waypoint, then
    to its final displacement, at most one full step a tick) for a whole episode.

    Args:
        core: a :class:`~origami_ros.envs.core.ReachCore` with ``n`` arms.
        library: the training goal library.
        n: number of demonstration episodes.
        seed: draw seed.

    Returns:
        Observations (M, obs) and actions (M, 3) in [-1, 1] of the steps before any collision.
    """
    draw = library.sample(np.random.default_rng(seed), n)
    core.set_stiffness(draw['stiffness'])
    core.reset()
    core.goal[:] = draw['goal']
    core.hint = draw['hint'].copy()
    core.obs_size = observation_size(core.n) + draw['hint'].shape[1]
    way, final = draw['hint'][:, :3], draw['hint'][:, 3:]
    passed = np.zeros(n, dtype=bool)

    def target(c: ReachCore) -> np.ndarray:
        np.logical_or(passed, np.all(np.abs(c.d_cmd - way) < 1e-9, axis=1), out=passed)
        return np.where(passed[:, None], final, way)

    return scripted_episodes(core, target, core.task.action_max_mm)


def evaluate_library(act: Callable[[np.ndarray], np.ndarray], library: GoalLibrary,
                     spec: TaskSpec, n: int, seed: int,
                     randomisation: Randomisation | None = None) -> dict:
    """Deterministic closed-loop episodes on ``n`` entries of ``library`` (training-time check).

    Args:
        act: policy, observations (B, obs) -> actions (B, 3) in [-1, 1].
        library: goal library (goals, designs, hints).
        spec: the task.
        n: number of entries (drawn with ``seed``).
        seed: draw seed (also of the randomisation).
        randomisation: model error per episode, or None for the exact design.

    Returns:
        As :func:`run_policy`.
    """
    draw = library.sample(np.random.default_rng(seed), n)
    core = ReachCore(spec, n, randomisation=randomisation, seed=seed)
    core.set_stiffness(draw['stiffness'])
    core.reset()
    core.goal[:] = draw['goal']
    core.hint = draw['hint'].copy()
    core.obs_size = observation_size(core.n) + draw['hint'].shape[1]
    return _run(core, spec, lambda t: np.asarray(act(core.observation()), dtype=np.float64),
                spec.max_steps)
