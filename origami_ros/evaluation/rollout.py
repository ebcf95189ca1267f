"""Offline evaluation of a checkpoint: deterministic rollout, summary, 3-D plot (no rclpy).

The episode is exactly the training environment's (:class:`origami_ros.envs.core.ReachCore`):
straight arm at D = 0, policy steps of at most ``action_max_mm``, the model warm-started
from the previous equilibrium, ``max_steps`` steps or a collision.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from origami_ros.coopt.checkpoint import LoadedPolicy
from origami_ros.envs.collision import arm_segments
from origami_ros.envs.core import ReachCore, guarded_actions
from origami_ros.envs.randomisation import Randomisation
from origami_ros.envs.tasks import TaskSpec, load_task
from origami_ros.files import save_figure


@dataclass
class Episode:
    """One deterministic episode. Arrays over steps (index 0 = start, straight arm)."""

    tips: np.ndarray                 # (T+1, 3) mm
    commands: np.ndarray             # (T+1, 3) mm commanded displacements
    distances: np.ndarray            # (T+1,) mm
    collisions: np.ndarray           # (T+1,) bool
    final_plate_poses: np.ndarray    # (N+1, 4, 4)
    stiffness: np.ndarray
    goal: np.ndarray
    obstacles: tuple
    converged: np.ndarray = field(default=None)

    def summary(self) -> dict:
        """Success, final / minimum distance (mm), collisions, steps, final tip, stiffness."""
        coll = bool(self.collisions.any())
        return {'success': bool(self.distances[-1] < 3.0 and not coll),
                'final_distance_mm': float(self.distances[-1]),
                'min_distance_mm': float(self.distances.min()),
                'collisions': int(self.collisions.sum()), 'collided': coll,
                'steps': int(len(self.tips) - 1),
                'final_tip_mm': [float(x) for x in self.tips[-1]],
                'stiffness': [float(x) for x in self.stiffness],
                'all_converged': bool(np.all(self.converged))}


def run_episode(policy: LoadedPolicy, stiffness: np.ndarray | None = None,
                task: str | None = None, guard: object = None) -> Episode:
    """Run the deterministic policy for one episode on the checkpoint's final design.

    Args:
        policy: the loaded checkpoint.
        stiffness: the design (3N,); default the checkpoint's.
        task: the task; default the checkpoint's.
        guard: a :class:`~origami_ros.guard.command_guard.CommandGuard` every command goes through
            (what ``policy_node`` does with ``command_guard`` on), or None: the policy alone.

    Returns:
        The episode.
    """
    spec = load_task(task or policy.task, n_modules=policy.n_modules)
    core = ReachCore(spec, 1)
    S = policy.stiffness if stiffness is None else np.asarray(stiffness, dtype=np.float64)
    core.set_stiffness(S[None])
    core.reset()
    tips = [core.eq.tip_position[0].copy()]
    cmds = [core.d_cmd[0].copy()]
    dists = [float(np.linalg.norm(tips[0] - spec.goal))]
    colls = [False]
    conv = [True]
    for _ in range(spec.max_steps):
        a = np.clip(np.asarray(policy.act(core.observation()[0]), dtype=np.float64), -1.0, 1.0)
        if guard is not None:
            a = guarded_actions(core, a[None], guard)[0]
        _, term, trunc, info = core.step(a[None])
        tips.append(info['tip_position'][0].copy())
        cmds.append(core.d_cmd[0].copy())
        dists.append(float(info['distance'][0]))
        colls.append(bool(info['collision'][0]))
        conv.append(bool(info['converged'][0]))
        if term[0] or trunc[0]:
            break
    return Episode(tips=np.array(tips), commands=np.array(cmds), distances=np.array(dists),
                   collisions=np.array(colls), final_plate_poses=core.eq.plate_poses[0].copy(),
                   stiffness=S.copy(), goal=spec.goal.copy(), obstacles=spec.obstacles,
                   converged=np.array(conv))


def evaluate_batch(act: Callable[[np.ndarray], np.ndarray], spec: TaskSpec,
                   stiffness: np.ndarray, episodes: int,
                   randomisation: Randomisation | None = None, seed: int = 0,
                   guard: object = None, true_arms: dict | None = None,
                   model: object = None) -> dict:
    """Deterministic closed-loop episodes of one design, all arms stepped together.

    With ``randomisation`` each episode runs on its own drawn arm (seeded by ``seed``); the
    observation carries the nominal design, as during training. Without it every episode is the
    same, so one is enough.

    Args:
        act: policy, observations (B, obs) -> actions (B, 3) in [-1, 1].
        spec: the task.
        stiffness: the nominal design (3N,).
        episodes: number of episodes B.
        randomisation: model error per episode, or None for the exact design.
        seed: seed of the randomisation draws.
        guard: a :class:`~origami_ros.guard.command_guard.CommandGuard` every proposed command goes
            through (shield and corrector, on the nominal design), or None: the policy alone.
        true_arms: the arms as they really are (``ReachCore.use_true_arms``; a true arm file
            under a controller of another, :mod:`origami_ros.calibration.control`).
        model: the controller's model (default the nominal).

    Returns:
        Arrays over episodes: ``success`` (B,) bool, ``final_distance_mm`` (B,),
        ``collided`` (B,) bool, ``steps`` (B,) int.
    """
    B = int(episodes)
    core = ReachCore(spec, B, randomisation=randomisation, seed=seed, model=model)
    core.set_stiffness(np.tile(np.asarray(stiffness, dtype=np.float64), (B, 1)))
    core.reset()
    if true_arms is not None:
        core.use_true_arms(**true_arms)
    done = np.zeros(B, dtype=bool)
    collided = np.zeros(B, dtype=bool)
    final = np.full(B, np.nan)
    steps = np.zeros(B, dtype=np.int64)
    obs = core.observation()
    while not done.all():
        a = np.clip(np.asarray(act(obs), dtype=np.float64).reshape(B, 3), -1.0, 1.0)
        if guard is not None:
            a = guarded_actions(core, a, guard)
        a[done] = 0.0           # finished arms hold still (their result is already recorded)
        _, term, trunc, info = core.step(a)
        live = ~done
        collided[live] |= info['collision'][live]
        steps[live] += 1
        end = live & (term | trunc)
        final[end] = info['distance'][end]
        done |= end
        obs = core.observation()
    return {'success': (final < spec.success_mm) & ~collided, 'final_distance_mm': final,
            'collided': collided, 'steps': steps}


def plot_episode(ep: Episode, path: str | Path, title: str = '') -> None:
    """Tip trajectory, final arm shape (all segments), goal and obstacles in 3-D (PNG)."""
    import matplotlib  # noqa: PLC0415 - lazy: plotting only when asked for
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415 - after the backend is chosen
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: PLC0415 - as above

    fig = plt.figure(figsize=(6.5, 6))
    ax = fig.add_subplot(projection='3d')
    p0, p1 = arm_segments(ep.final_plate_poses)
    for a, b in zip(p0, p1):
        ax.plot(*np.stack([a, b]).T, color='0.35', lw=1.0)
    ax.plot(*ep.tips.T, color='tab:blue', lw=2, label='tip trajectory')
    ax.scatter(*ep.tips[0], color='tab:blue', marker='o', s=30, label='start')
    ax.scatter(*ep.goal, color='tab:red', marker='*', s=150, label='goal')
    for o in ep.obstacles:
        c = o.faces() if hasattr(o, 'faces') else (
            [o.corners()] if hasattr(o, 'corners') else None)
        if c is not None:
            ax.add_collection3d(Poly3DCollection(list(np.asarray(c)), alpha=0.3,
                                                 facecolor='tab:orange', edgecolor='tab:orange'))
    ax.set_xlabel('x (mm)')
    ax.set_ylabel('y (mm)')
    ax.set_zlabel('z (mm)')
    lim = 110
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_zlim(-10, 200)
    s = ep.summary()
    ax.set_title(title or f"final distance {s['final_distance_mm']:.1f} mm, "
                          f"collided: {s['collided']}")
    ax.legend(loc='upper left', fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
