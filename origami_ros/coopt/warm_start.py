"""Model-based warm start of the design distribution (the improved co-optimisation, ``coopt_mb``).

The forward model is cheap (a batch of 512 quasi-static path solves takes ~0.5 s on one core),
RL is not. Blind score-function search over designs rarely finds one that can reach behind the
walls, so before PPO starts, a cross-entropy search over *pairs* (design ``z``,
tendon displacement ``D``) asks the model directly: which designs can put the tip on the goal
with a collision-free path? Each generation samples ``population`` pairs from a diagonal
Gaussian, solves the straight path ``0 -> D`` in ``waypoints`` warm-started steps, checks every
waypoint for a collision with the training safety margin, and scores

    score = |tip(D) - goal| (mm) + penalty * 1(any waypoint within the margin of an obstacle),

refits the Gaussian to the ``elite_frac`` best pairs and repeats. The design distribution's means
start at the elites' mean design and its standard deviations at their spread (floored at
``std_floor``, so the co-optimisation keeps exploring around it).

The same search also yields demonstrations: the good elite pairs, each driven straight to its
displacement by a scripted controller (:func:`demonstrations`), to which the PPO policy's mean is
fitted before training (:func:`behaviour_clone`). PPO and the paper's design update then run as
usual from there, closed loop and under the training randomisation.
"""
from __future__ import annotations

import numpy as np
import torch
from stable_baselines3.common.running_mean_std import RunningMeanStd

from origami_ros.envs.arm_kernels import BoxSet, arm_collisions
from origami_ros.envs.core import ReachCore
from origami_ros.envs.scripted import scripted_episodes
from origami_ros.envs.tasks import TaskSpec
from origami_ros.model import ForwardModel

from .distribution import DesignDistribution


def score_pairs(fm: ForwardModel, task: TaskSpec, S: np.ndarray, D: np.ndarray, margin_mm: float,
                waypoints: int = 4, penalty: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the goal at the end of the straight path 0 -> D, and whether the path is clear.

    Args:
        fm: forward model.
        task: the task (goal, obstacles).
        S: designs (B, 3N).
        D: tendon displacements (B, 3), mm, in ``[0, d_max]``.
        margin_mm: clearance the path must keep from every obstacle (mm).
        waypoints: number of equally spaced points on the path that are solved and checked.
        penalty: added to the score of a path that comes within the margin (mm).

    Returns:
        ``score`` (B,) mm (distance, plus ``penalty`` if not clear or not converged), and
        ``distance`` (B,) mm.
    """
    eq = None
    clear = np.ones(len(S), dtype=bool)
    boxes = BoxSet(task.obstacles) if task.obstacles else None
    for k in range(1, waypoints + 1):
        eq = fm.solve_batch(D * (k / waypoints), S, start=eq)
        if boxes is not None:   # collision.in_collision's answer, compiled (envs.arm_kernels)
            clear &= ~arm_collisions(eq.plate_poses, boxes, (margin_mm,))[:, 0]
    dist = np.linalg.norm(eq.tip_position - task.goal, axis=1)
    return dist + penalty * ~(clear & eq.converged), dist


def model_warm_start(dist: DesignDistribution, task: TaskSpec, fm: ForwardModel, seed: int,
                     population: int = 512, generations: int = 12, elite_frac: float = 0.1,
                     margin_mm: float = 3.0, std_floor: float = 0.1, waypoints: int = 4,
                     demo_max_mm: float = 5.0) -> dict:
    """Move ``dist`` (in place) onto designs the model finds can reach the goal.

    Args:
        dist: the design distribution (its current means / stds seed the search).
        task: the task.
        fm: forward model.
        seed: seed of the search.
        population: pairs per generation.
        generations: cross-entropy generations.
        elite_frac: fraction of pairs the Gaussian is refitted to.
        margin_mm: safety clearance of the path (mm; at least the model's collision clearance).
        std_floor: smallest standard deviation of the design (normalised units) after the search.
        waypoints: path points solved and checked per pair.
        demo_max_mm: elite pairs of the last three generations scoring below this are kept as
            ``demo_pairs`` (for :func:`demonstrations`).

    Returns:
        A report: per-generation best and elite-median score (mm), the best pair found
        (``best_stiffness``, ``best_displacement_mm``), ``demo_pairs``, the new means and stds,
        and the number of model solves.
    """
    rng = np.random.default_rng(seed)
    n_el = max(2, int(round(elite_frac * population)))
    d_max = fm.params.d_max
    mz, sz = dist.mean_np, dist.std
    mD, sD = None, None
    hist = []
    best = (np.inf, None, None)
    pairs: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    for g in range(generations):
        z = mz + sz * rng.standard_normal((population, dist.dim))
        if mD is None:
            D = rng.uniform(0.0, d_max, (population, 3))
        else:
            D = np.clip(mD + sD * rng.standard_normal((population, 3)), 0.0, d_max)
        S = dist.to_stiffness(z)
        score, d = score_pairs(fm, task, S, D, margin_mm, waypoints)
        el = np.argsort(score)[:n_el]
        if score[el[0]] < best[0]:
            best = (float(score[el[0]]), S[el[0]].copy(), D[el[0]].copy())
        pairs.append((S[el], D[el], score[el]))
        zc = np.clip(z[el], -1.0, 1.0)
        mz, sz = zc.mean(0), np.maximum(zc.std(0), 0.02)
        mD, sD = D[el].mean(0), np.maximum(D[el].std(0), 1.0)
        hist.append({'generation': g, 'best_score_mm': float(score[el[0]]),
                     'elite_median_score_mm': float(np.median(score[el]))})
    with torch.no_grad():
        dist.mean.copy_(torch.as_tensor(mz))
        dist.log_std.copy_(torch.as_tensor(np.log(np.maximum(sz, std_floor))))
    S_all, D_all, sc_all = (np.concatenate(x) for x in zip(*pairs[-3:]))
    good = sc_all < demo_max_mm
    return {'generations': hist, 'best_score_mm': best[0],
            'demo_pairs': {'stiffness': S_all[good].tolist(),
                           'displacement_mm': D_all[good].tolist()},
            'best_stiffness': [float(x) for x in best[1]],
            'best_displacement_mm': [float(x) for x in best[2]],
            'mean': [float(x) for x in mz], 'std': [float(x) for x in dist.std],
            'solves': int(population * generations * waypoints)}


def demonstrations(venv_core: ReachCore, pairs: dict,
                   action_max_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Scripted episodes that drive each pair's tendons straight to its displacement and hold.

    Each arm of ``venv_core`` (a :class:`~origami_ros.envs.core.ReachCore`, with the training
    randomisation if any) runs one pair: design ``S`` in the observation, action
    ``clip((D - d_cmd) / action_max, -1, 1)`` every step for a whole episode.

    Args:
        venv_core: a core with as many arms as pairs.
        pairs: ``stiffness`` (E, 3N) and ``displacement_mm`` (E, 3).
        action_max_mm: the task's largest tendon change per step (mm).

    Returns:
        Observations (E * T, obs) and actions (E * T, 3) in [-1, 1].
    """
    S = np.asarray(pairs['stiffness'], dtype=np.float64)
    D = np.asarray(pairs['displacement_mm'], dtype=np.float64)
    venv_core.set_stiffness(S)
    venv_core.reset()
    return scripted_episodes(venv_core, lambda core: D, action_max_mm)


def behaviour_clone(model: object, vec: object, obs: np.ndarray, act: np.ndarray, epochs: int = 30,
                    batch: int = 256, lr: float = 1e-3, seed: int = 0) -> float:
    """Fit the PPO policy's mean action to demonstrations (MSE), before PPO starts.

    The VecNormalize observation statistics are first updated with the demonstrations, so the
    policy sees them normalised as it will in training.

    Args:
        model: the SB3 PPO model.
        vec: its VecNormalize wrapper.
        obs: raw observations (M, obs).
        act: actions (M, 3) in [-1, 1].
        epochs: passes over the data.
        batch: minibatch size.
        lr: Adam learning rate.
        seed: shuffling seed.

    Returns:
        The final mean squared error.
    """
    vec.obs_rms.update(obs.astype(np.float64))
    x = torch.as_tensor(vec.normalize_obs(obs), dtype=torch.float32)
    y = torch.as_tensor(act, dtype=torch.float32)
    pol = model.policy
    params = list(pol.mlp_extractor.policy_net.parameters()) + list(pol.action_net.parameters())
    if pol.share_features_extractor is False:
        params += list(pol.pi_features_extractor.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    g = torch.Generator().manual_seed(seed)
    loss = torch.tensor(np.nan)
    pol.set_training_mode(True)
    for _ in range(epochs):
        perm = torch.randperm(len(x), generator=g)
        for i in range(0, len(x), batch):
            idx = perm[i:i + batch]
            mean = pol.get_distribution(x[idx]).distribution.mean
            loss = ((mean - y[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    pol.set_training_mode(False)
    return float(loss.detach())


class FrozenRunningMeanStd(RunningMeanStd):
    """Observation statistics that no longer change: :meth:`update` does nothing.

    Put in place of a ``VecNormalize``'s ``obs_rms`` after the demo start
    (:func:`freeze_obs_stats`); it is pickled with the wrapper, so a saved ``vecnormalize.pkl``
    and a resumed run keep the frozen statistics.
    """

    @classmethod
    def of(cls, rms: RunningMeanStd) -> FrozenRunningMeanStd:
        """A frozen copy of ``rms`` (mean, var and count)."""
        new = cls(shape=rms.mean.shape)
        new.mean, new.var, new.count = rms.mean.copy(), rms.var.copy(), float(rms.count)
        return new

    def update(self, arr: np.ndarray) -> None:
        """Ignore ``arr``: the statistics are frozen."""

    def update_from_moments(self, batch_mean: np.ndarray, batch_var: np.ndarray,
                            batch_count: float) -> None:
        """Ignore the batch's moments: the statistics are frozen."""


def freeze_obs_stats(vec: object) -> None:
    """Freeze a ``VecNormalize``'s observation statistics where they stand (in place).

    After :func:`behaviour_clone` the policy's mean was fitted on observations normalised with
    the demonstrations' statistics. With running statistics, the rollouts of the (wider,
    stochastic) PPO policy move them within a few rollouts, so the same raw state reaches the
    cloned network as a different input and the cloned behaviour is lost before PPO has
    improved anything (on two_obstacles seed 4 the deterministic policy on the same
    design and weights is 2.4 mm from the goal with the demo statistics and 18 mm with the
    running ones after 82 k steps, ``tools/diag_demo_start.py``). Freezing them keeps PPO's
    input space fixed. The return statistics (reward normalisation) keep running.
    """
    vec.obs_rms = FrozenRunningMeanStd.of(vec.obs_rms)
