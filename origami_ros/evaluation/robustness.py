"""Robustness of a checkpoint to model error: success, distance and collisions per error level.

Each level is a :class:`~origami_ros.envs.randomisation.Randomisation` (uniform, per episode and
per VSJ / arm); every level runs ``episodes`` deterministic closed-loop episodes on drawn arms
seeded by ``seed`` and the level's index, so every checkpoint meets the same arms. The policy
observes the nominal design, as on the real arm. Every checkpoint is evaluated twice on the
same arms: the policy alone, and the policy with the command guard
(:mod:`origami_ros.guard`: shield and terminal corrector on the nominal model, what
``policy_node`` deploys). Any-goal checkpoints run on the planner-feasible plans of seeded
held-out goals (:func:`held_out_plans`). No rclpy.
"""
from __future__ import annotations

from collections.abc import Collection, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import least_squares
from tqdm import tqdm

from origami_ros.design.goal_library import plan_goals
from origami_ros.design.rollout import run_policy
from origami_ros.envs.collision import min_clearance
from origami_ros.envs.randomisation import Randomisation
from origami_ros.envs.tasks import load_task, observation_size
from origami_ros.evaluation.rollout import evaluate_batch
from origami_ros.files import save_figure, write_json, write_text
from origami_ros.guard.command_guard import guard_for_task
from origami_ros.guard.settings import load_guard_settings

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

    from origami_ros.coopt.checkpoint import LoadedPolicy
    from origami_ros.design.plan import ReachPlan
    from origami_ros.envs.core import ReachCore
    from origami_ros.guard.command_guard import CommandGuard
    from origami_ros.guard.settings import CorrectorSettings, ShieldSettings
    from origami_ros.model import Equilibrium

# (label, kind, size, randomisation); kind groups the levels for the plot's x axes
LEVELS: list[tuple[str, str, float, Randomisation | None]] = [
    ('exact', 'exact', 0.0, None),
    ('±0.02 abs', 'abs', 0.02, Randomisation(stiffness_abs=0.02)),
    ('±0.05 abs', 'abs', 0.05, Randomisation(stiffness_abs=0.05)),
    ('±0.10 abs', 'abs', 0.10, Randomisation(stiffness_abs=0.10)),
    ('±0.15 abs', 'abs', 0.15, Randomisation(stiffness_abs=0.15)),
    ('±0.20 abs', 'abs', 0.20, Randomisation(stiffness_abs=0.20)),
    ('±5 %', 'rel', 0.05, Randomisation(stiffness_rel=0.05)),
    ('±10 %', 'rel', 0.10, Randomisation(stiffness_rel=0.10)),
    ('±20 %', 'rel', 0.20, Randomisation(stiffness_rel=0.20)),
    ('±10 % force limit', 'force_limit', 0.10, Randomisation(force_limit_rel=0.10)),
]


ARM_DRAW_SEED_STRIDE = 100   # draw k of level i uses seed + i + ARM_DRAW_SEED_STRIDE * k
# Why an any-goal episode missed (explain_misses): what any command does on the true arm
MISS_CAUSES = ('out of reach', 'only near a wall', 'controller')
PENALTY = 30.0         # residual per mm of clearance short of the penalty's aim (tip error, mm)
PENALTY_AIM_MM = 0.1   # the penalty aims this far beyond the margin: a penalised optimum sits a
                       # little short of its aim, and only commands that keep the margin count


def _check_arguments(policy: object, plans: object, arm_draws: int, explain: object) -> bool:
    """Whether ``policy`` is an any-goal checkpoint (ValueError: what robustness refuses)."""
    any_goal = policy.obs_size != observation_size(policy.n_modules)
    if any_goal and not plans:
        raise ValueError(f'{policy.path}: an any-goal checkpoint (observation {policy.obs_size}) '
                         'needs plans of held-out goals')
    if int(arm_draws) != arm_draws or arm_draws < 1:
        raise ValueError(f'arm_draws must be a whole number >= 1, got {arm_draws!r}')
    unknown = set(explain) - {lv[0] for lv in LEVELS}
    if unknown:
        raise ValueError(f'explain: unknown levels {sorted(unknown)}; '
                         f'levels: {[lv[0] for lv in LEVELS]}')
    return any_goal


def robustness(policy: LoadedPolicy, episodes: int = 32, seed: int = 0,
               guard: CommandGuard | None = None, plans: Sequence[ReachPlan] | None = None,
               arm_draws: int = 1, explain: Collection[str] = (),
               progress: bool = False) -> list[dict]:
    """Evaluate one loaded checkpoint at every level of :data:`LEVELS`.

    A task checkpoint runs its own design toward the task's goal; an any-goal checkpoint runs
    on ``plans`` (planner-feasible held-out goals, each with its design and plan hint), one
    episode per plan at every level (the exact level included: the goals differ).

    Args:
        policy: a :class:`~origami_ros.coopt.checkpoint.LoadedPolicy`.
        episodes: episodes per perturbed level of a task checkpoint (the exact level runs
            one: it is deterministic).
        seed: base seed of the drawn arms (level ``i`` uses ``seed + i``).
        guard: a :class:`~origami_ros.guard.command_guard.CommandGuard` every command goes through
            (policy + shield / corrector), or None: the policy alone.
        plans: the plans of an any-goal checkpoint (list of
            :class:`~origami_ros.design.planner.ReachPlan`).
        arm_draws: any-goal checkpoints: arms each plan meets per perturbed level (draw ``k``
            of level ``i`` seeded ``seed + i + ARM_DRAW_SEED_STRIDE * k``; draw 0 is the
            single-draw evaluation), so a level has ``len(plans) * arm_draws`` episodes.
            One draw of 32-64 goals moves a level by 1-3 goals, a few draws show
            whether a rate holds. The exact level runs once. Task checkpoints: ``episodes``.
        explain: any-goal checkpoints: labels of the levels whose misses are explained
            (:func:`explain_misses`, against the guard's shield margin, 0 without a shield):
            their rows get ``misses_by_cause`` and ``misses``.
        progress: a progress bar over the levels.

    Raises:
        ValueError: an any-goal checkpoint without ``plans``, ``arm_draws`` < 1, or an
            unknown level in ``explain``.

    Returns:
        One row per level: ``level``, ``kind``, ``size``, ``episodes``, ``success_rate``,
        ``collision_rate``, ``final_distance_median_mm``, ``final_distance_p90_mm``; an
        any-goal checkpoint's rows also split the success by the planner's rating of the goal
        before the arm moved (:attr:`~origami_ros.design.planner.ReachPlan.rated_robust`):
        ``rated_robust_episodes`` and ``success_rate_rated_robust`` /
        ``success_rate_rated_fragile`` (None where a group is empty).
    """
    any_goal = _check_arguments(policy, plans, arm_draws, explain)
    margin = guard.shield.margin_mm if guard is not None and guard.shield is not None else 0.0
    spec = load_task(policy.task, n_modules=policy.n_modules)
    robust_rated = np.array([p.rated_robust for p in plans]) if any_goal else None
    rows = []
    for i, (label, kind, size, rnd) in enumerate(tqdm(LEVELS, desc=f'levels {policy.task}',
                                                      disable=not progress, leave=False)):
        if any_goal:
            draws = [run_policy(policy, plans, spec, randomisation=rnd,
                                seed=seed + i + ARM_DRAW_SEED_STRIDE * k, guard=guard)
                     for k in range(1 if rnd is None else int(arm_draws))]
            r = {key: np.concatenate([d[key] for d in draws])
                 for key in ('final_distance_mm', 'success', 'collided')}
            n = len(r['success'])
            rated = np.tile(robust_rated, len(draws))
        else:
            n = 1 if rnd is None else int(episodes)
            r = evaluate_batch(policy.act, spec, policy.stiffness, n, randomisation=rnd,
                               seed=seed + i, guard=guard)
        d = r['final_distance_mm']
        row = {'level': label, 'kind': kind, 'size': size, 'episodes': n,
               'success_rate': float(r['success'].mean()),
               'collision_rate': float(r['collided'].mean()),
               'final_distance_median_mm': float(np.median(d)),
               'final_distance_p90_mm': float(np.percentile(d, 90))}
        if any_goal:
            row.update(_by_rating(r['success'], rated))
            if label in explain:
                misses = [dict(m, draw=k) for k, dr in enumerate(draws)
                          for m in explain_misses(dr, plans, margin)]
                row['misses_by_cause'] = {c: sum(m['cause'] == c for m in misses)
                                          for c in MISS_CAUSES}
                row['misses'] = misses
        rows.append(row)
    return rows


def best_commands(core: ReachCore, k: int, starts: Iterable[ArrayLike],
                  margin_mm: float | None) -> tuple[float, float, list]:
    """Closest tip approach to arm ``k``'s goal over the tendon commands on its true arm.

    A bounded least squares (scipy) on the tip error over the three commands, the design fixed,
    on arm ``k`` of ``core`` as it really is (true stiffness, force limit, joint stiffness,
    tendon offset), from each of ``starts``; with ``margin_mm`` the clearance short of it is a
    penalty and only commands that keep it count. A local search: a command it misses may exist.

    Args:
        core: a rollout's :class:`~origami_ros.envs.core.ReachCore`.
        k: the arm.
        starts: commands (mm) to start from.
        margin_mm: None: obstacles ignored; else the clearance (mm, beyond the collision
            clearance) a command must keep.

    Returns:
        ``(distance mm, its clearance mm, command mm)`` of the best start (``inf``, nan, None:
        no start ended at a command that keeps the margin).
    """
    spec = core.task
    d_max = spec.d_max_mm

    def solve(d: np.ndarray) -> Equilibrium:
        return core.solve_true(np.clip(d, 0.0, d_max)[None], arms=[k])

    def clearance(eq: Equilibrium) -> float:
        if not spec.obstacles:
            return np.inf
        return float(min_clearance(eq.plate_poses, spec.obstacles,
                                   clearance=core.model.params.clearance)[0])

    def res(d: np.ndarray) -> np.ndarray:
        eq = solve(d)
        r = eq.tip_position[0] - core.goal[k]
        if margin_mm is None:
            return r
        return np.append(r, PENALTY * max(0.0, margin_mm + PENALTY_AIM_MM - clearance(eq)))

    best = (np.inf, np.nan, None)
    for d0 in starts:
        sol = least_squares(res, np.clip(d0, 0.0, d_max), bounds=(0.0, d_max),
                            diff_step=1e-3, max_nfev=150)
        eq = solve(sol.x)
        dist = float(np.linalg.norm(eq.tip_position[0] - core.goal[k]))
        clr = clearance(eq)
        if (margin_mm is None or clr >= margin_mm) and dist < best[0]:
            best = (dist, clr, np.round(sol.x, 2).tolist())
    return best


def explain_misses(result: dict, plans: Sequence[ReachPlan], margin_mm: float) -> list[dict]:
    """Why each missed episode of an any-goal run missed, asked of the arm it ran on.

    For every episode of ``result`` (:func:`~origami_ros.design.rollout.run_policy`) that
    missed, :func:`best_commands` from its last command, the plan's command and the middle of
    the range, without and with ``margin_mm`` (the shield's clearance). The cause is
    ``out of reach`` (no command found brings the tip within the success radius), ``only near
    a wall`` (only commands closer to an obstacle than the margin do) or ``controller`` (one
    that keeps the margin does: the closed loop missed it). The first two are what this local
    search found, not proofs.

    Args:
        result: the run's result (``success``, ``commands``, ``final_distance_mm``,
            ``collided``, and ``core``: the arms it ran on).
        plans: the run's plans.
        margin_mm: the shield's margin beyond the collision clearance, mm.

    Returns:
        One dict per miss: ``goal`` (index into ``plans``), ``final_distance_mm``,
        ``collided``, ``rated_robust``, ``best_any_mm``, ``best_with_margin_mm``, ``cause``.
    """
    core = result['core']
    spec = core.task
    out = []
    for k in np.nonzero(~np.asarray(result['success']))[0]:
        starts = [result['commands'][k, -1], plans[k].tendon_path[-1],
                  np.full(3, 0.5 * spec.d_max_mm)]
        free = best_commands(core, k, starts, None)
        kept = best_commands(core, k, starts, margin_mm) if spec.obstacles else free
        cause = ('out of reach' if free[0] >= spec.success_mm else
                 'only near a wall' if kept[0] >= spec.success_mm else 'controller')
        out.append({'goal': int(k), 'final_distance_mm': float(result['final_distance_mm'][k]),
                    'collided': bool(result['collided'][k]),
                    'rated_robust': bool(plans[k].rated_robust),
                    'best_any_mm': free[0], 'best_with_margin_mm': kept[0], 'cause': cause})
    return out


def _by_rating(success: np.ndarray, rated: np.ndarray) -> dict:
    """Success split by the planner's rating of each episode's goal (None: no such goal)."""
    return {'rated_robust_episodes': int(rated.sum()),
            'success_rate_rated_robust': float(success[rated].mean()) if rated.any() else None,
            'success_rate_rated_fragile': (float(success[~rated].mean()) if (~rated).any()
                                           else None)}


def held_out_plans(task: str, n_goals: int, seed: int = 2, n_modules: int = 5,
                   progress: bool = False) -> list:
    """Planner-feasible plans of ``n_goals`` uniform goals of the task's region (``seed``).

    The held-out goals of :mod:`origami_ros.design.evaluate` (its first ``n_goals``); the
    any-goal training library used seed 1. ``progress``: a progress bar (the CLIs; 128 goals
    take minutes).
    """
    spec = load_task(task, n_modules=n_modules)
    goals = spec.goal_region.sample(np.random.default_rng(seed), n_goals)
    return [p for p in plan_goals(task, goals, n_modules, seed=seed, time_limit_s=10.0,
                                  progress=progress) if p.feasible]


def robustness_with_guard(policy: LoadedPolicy, episodes: int = 32, seed: int = 0,
                          guard_settings: tuple[ShieldSettings | None,
                                                CorrectorSettings | None] | None = None,
                          plans: Sequence[ReachPlan] | None = None, arm_draws: int = 1,
                          explain: Collection[str] = (),
                          progress: bool = False) -> dict[str, list[dict]]:
    """:func:`robustness` of the policy alone and with the command guard, same arms.

    Args:
        policy: the loaded checkpoint.
        episodes: as :func:`robustness`.
        seed: as :func:`robustness`.
        guard_settings: ``(shield, corrector)`` settings; default ``config/safety_shield.yaml``.
        plans: as :func:`robustness` (any-goal checkpoints).
        arm_draws: as :func:`robustness`.
        explain: as :func:`robustness`, for the run with the guard (the deployed controller).
        progress: as :func:`robustness`.

    Returns:
        ``{'policy': rows, 'policy + guard': rows}``.
    """
    spec = load_task(policy.task, n_modules=policy.n_modules)
    sh, co = guard_settings if guard_settings is not None else load_guard_settings()
    return {'policy': robustness(policy, episodes, seed, plans=plans, arm_draws=arm_draws,
                                 progress=progress),
            'policy + guard': robustness(policy, episodes, seed, plans=plans,
                                         guard=guard_for_task(spec, sh, co),
                                         arm_draws=arm_draws, explain=explain,
                                         progress=progress)}


def largest_tolerated_abs_error(rows: list[dict], threshold: float = 0.95) -> float:
    """Largest absolute stiffness error up to which success stays >= ``threshold`` (0 if none)."""
    best = 0.0
    for r in sorted((r for r in rows if r['kind'] == 'abs'), key=lambda r: r['size']):
        if r['success_rate'] < threshold:
            break
        best = r['size']
    return best


def write_report(results: dict[str, list[dict]], out: Path) -> None:
    """``robustness.md`` / ``robustness.json`` and ``robustness.png`` for several checkpoints.

    Args:
        results: checkpoint label -> rows of :func:`robustness`.
        out: output folder.
    """
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / 'robustness.json', results)
    write_text(out / 'robustness.md', '\n'.join(_report_lines(results)) + '\n')
    _plot_report(results, out)


def _report_lines(results: dict[str, list[dict]]) -> list[str]:
    """The Markdown tables of the report."""
    labels = [lv[0] for lv in LEVELS]
    lines = ['| checkpoint | ' + ' | '.join(labels) + ' |', '|---|' + '---|' * len(labels)]
    for name, rows in results.items():
        # one decimal: 95.4 % and 94.6 % are either side of a 95 % target, and one collision
        # in 500 episodes is not 0 %
        cells = [f"{100 * r['success_rate']:.1f} % / {r['final_distance_median_mm']:.1f} mm / "
                 f"{100 * r['collision_rate']:.1f} %" for r in rows]
        lines.append(f'| {name} | ' + ' | '.join(cells) + ' |')
    lines.append('')
    lines.append('Cells: success / median final distance / episodes with a collision. '
                 '"+ guard": the same arms with the command guard (origami_ros/guard/, '
                 'config/safety_shield.yaml).')
    rated = {name: rows for name, rows in results.items() if 'rated_robust_episodes' in rows[0]}
    if rated:
        lines += ['', ('Any-goal checkpoints, success by the planner\'s rating of the goal '
                       'before the arm moved (ReachPlan.rated_robust: scenario score >= 0.75; '
                       'policy_node warns on a goal rated fragile):'), '',
                  '| checkpoint | goals rated robust | ' + ' | '.join(labels) + ' |',
                  '|---|---|' + '---|' * len(labels)]

        def pct(v: float | None) -> str:
            return '–' if v is None else f'{100 * v:.1f} %'
        for name, rows in rated.items():
            share = rows[0]['rated_robust_episodes'] / rows[0]['episodes']
            cells = [f"{pct(r['success_rate_rated_robust'])} / "
                     f"{pct(r['success_rate_rated_fragile'])}" for r in rows]
            lines.append(f'| {name} | {100 * share:.0f} % | ' + ' | '.join(cells) + ' |')
        lines += ['', 'Cells: success on the goals rated robust / on those rated fragile.']
    explained = [(name, r) for name, rows in results.items() for r in rows
                 if 'misses_by_cause' in r]
    if explained:
        lines += ['', ('Why the misses missed (robustness.explain_misses: a bounded least '
                       'squares over the commands on each true arm; "only near a wall": only '
                       'commands closer than the shield\'s margin reach the goal):'), '']
        for name, r in explained:
            fragile = sum(not m['rated_robust'] for m in r['misses'])
            causes = ', '.join(f'{v} {c}' for c, v in r['misses_by_cause'].items())
            lines.append(f"- {name}, {r['level']}: {len(r['misses'])} misses in "
                         f"{r['episodes']} episodes: {causes}; {fragile} on goals rated fragile")
    return lines


def _plot_report(results: dict[str, list[dict]], out: Path) -> None:
    import matplotlib  # noqa: PLC0415 - lazy: plotting only when reporting
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415 - after the backend is chosen

    # the plot: checkpoints that succeed on the exact arm (with or without the guard), each
    # policy and its "+ guard" run in one colour (solid / dashed); the table has them all
    shown = [n for n, rows in results.items()
             if max(r['success_rate'] for r in rows if r['kind'] == 'exact') > 0.0
             or max(r['success_rate'] for r in results.get(n + ' + guard', rows)
                    if r['kind'] == 'exact') > 0.0]
    bases = list(dict.fromkeys(n.removesuffix(' + guard') for n in shown))
    colours = plt.cm.tab20(np.linspace(0, 1, max(len(bases), 1)))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), sharey=True)
    for name in shown:
        rows = results[name]
        colour = colours[bases.index(name.removesuffix(' + guard'))]
        ex = next(r for r in rows if r['kind'] == 'exact')
        for ax, kind in zip(axes, ('abs', 'rel')):
            pts = [(0.0, ex['success_rate'])] + [(r['size'], r['success_rate'])
                                                  for r in rows if r['kind'] == kind]
            x, y = zip(*pts)
            ax.plot(x, y, '--' if name.endswith('+ guard') else '-', marker='o', ms=2.5,
                    lw=1.2, color=colour, label=name)
    axes[0].set_xlabel('absolute stiffness error (uniform ±, model units)')
    axes[1].set_xlabel('relative stiffness error (uniform ±, fraction)')
    axes[0].set_ylabel('success')
    for ax in axes:
        ax.axhline(0.95, color='k', lw=0.8, ls=':')
        ax.set_ylim(-0.05, 1.05)
        ax.grid(alpha=0.3)
    fig.legend(*axes[0].get_legend_handles_labels(), loc='center left',
               bbox_to_anchor=(0.99, 0.5), fontsize=6, frameon=False)
    fig.suptitle('solid: policy alone; dashed: policy + guard', fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / 'robustness.png', dpi=110, bbox_inches='tight')
    plt.close(fig)
