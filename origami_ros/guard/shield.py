"""The command guard's safety shield (no rclpy).

**Safety shield** (:class:`ShieldSettings`): before a command is sent, the arm it would give
is predicted and its clearance to the task's obstacles checked with a margin. The prediction
is the measured arm plus the nominal model's change: every arm segment end point is
``measured + (nominal(D_new) - nominal(D_now))``, where ``nominal(.)`` is the nominal model's
equilibrium followed quasi-statically along the commands actually sent (warm-started, one
batched solve per candidate) and ``measured`` is the forward kinematics of the measured chords.
On the exact model the prediction is exact; under stiffness error only the *change* over one
step (<= 5 mm per tendon) is mispredicted, not the arm's offset from the nominal shape. That
change can still be off by a millimetre or more where the real arm's joints start to fold or
its tendons stall at other tensions than the nominal's, so the prediction is made with a small
ensemble (``ensemble_rel``: the nominal design and the design scaled by ``1 -+ 0.2``, each
followed along the commands sent) and the smallest predicted distance counts. A
candidate is safe when its predicted smallest segment-obstacle distance is at least
``clearance + margin_mm`` (the 1 mm success clearance is never loosened), or, where the arm is
already closer than that, when it does not come closer. Candidates, tried in order of how much
of the proposed step they keep: the proposal, the step with one or two tendons held, each at
the ``scales`` fractions; holding the command (the arm stays where it is, quasi-statically) is
always safe. The first safe candidate is sent. If the measured chords do not reproduce the
measured tip (forward kinematics off by more than ``fk_tolerance_mm``), the state is not
trusted and the command is held.
"""
from __future__ import annotations

import itertools
from dataclasses import fields

import numpy as np

from origami_ros.envs.collision import ArmGeometry, arm_segments, segment_box_distance
from origami_ros.envs.randomisation import perturbed_arm_model
from origami_ros.guard.settings import HELD, SHRUNK, UNTRUSTED, ShieldSettings
from origami_ros.model import Equilibrium, ForwardModel

__all__ = ['NominalTracker', 'Shield']


def _candidate_factors(scales: tuple[float, ...]) -> np.ndarray:
    """Per-tendon factors of the proposed step, (C, 3), most of the step kept first."""
    masks = [np.array(m, dtype=float) for m in itertools.product((1.0, 0.0), repeat=3)
             if any(m)]
    cand = {tuple(s * m) for s in scales for m in masks}
    # prefer what keeps most of the step: fewest held tendons, then the largest fraction
    return np.array(sorted(cand, key=lambda f: (-np.count_nonzero(f), -max(f), f)))


class NominalTracker:
    """Equilibria of the guard's predictors at the commands it let through.

    The predictors are ``(stiffness factor, model)`` pairs, the nominal model and design first
    (factor 1.0); with ``ensemble_rel`` > 0 also the design scaled by ``1 -+ ensemble_rel`` on
    the perturbed arm's model (the shield's ensemble, module docstring).

    Args:
        model: the nominal forward model.
        ensemble_rel: the ensemble's relative stiffness change (0: the nominal model only).

    Attributes:
        members: the predictors, ``[(factor, model), ...]``.
        tracked: ``{factor: Equilibrium}`` of the current commands (batched).
    """

    def __init__(self, model: ForwardModel, ensemble_rel: float = 0.0):
        self.members: list[tuple[float, ForwardModel]] = [(1.0, model)]
        if ensemble_rel > 0.0:
            wide = perturbed_arm_model(model)
            self.members += [(1.0 - ensemble_rel, wide), (1.0 + ensemble_rel, wide)]
        self.tracked: dict[float, Equilibrium] = {}

    def at(self, d_cur: np.ndarray, S: np.ndarray, member: int = 0) -> Equilibrium:
        """Equilibria of a predictor at the current commands, re-solved where not tracked.

        The tracked equilibria follow the commands the guard let through; an arm whose command
        or design differs from the tracked one (a new episode, a command changed elsewhere) is
        solved again from the straight arm along the straight path to its command.

        Args:
            d_cur: (B, 3) current commands, mm.
            S: (B, 3N) the nominal design.
            member: index into the predictors (0: the nominal model and design).
        """
        factor, model = self.members[member]
        S = S * factor
        B = d_cur.shape[0]
        eq = self.tracked.get(factor)
        if eq is None or len(eq) != B:
            stale = np.ones(B, dtype=bool)
        else:
            stale = (np.abs(eq.command - d_cur).max(axis=1) > 1e-9) | \
                (np.abs(eq.stiffness - S).max(axis=1) > 1e-12)
        if stale.all():
            self.tracked[factor] = model.solve_batch(d_cur, S)
        elif stale.any():
            fresh = model.solve_batch(d_cur[stale], S[stale])
            for f in fields(Equilibrium):
                getattr(eq, f.name)[stale] = getattr(fresh, f.name)
        return self.tracked[factor]


class Shield:
    """The safety shield of ``B`` arms (module docstring).

    Args:
        settings: the shield's settings.
        obstacles: the obstacles as box rows (:func:`origami_ros.envs.collision.
            box_arrays`).
        model: the nominal forward model.
        tracker: the predictors and their tracked equilibria (shared with the guard).
        d_max_mm: commands stay in ``[0, d_max_mm]``.
    """

    def __init__(self, settings: ShieldSettings, obstacles: np.ndarray, model: ForwardModel,
                 tracker: NominalTracker, d_max_mm: float):
        self.settings = settings
        self.obstacles = obstacles
        self.model = model
        self.tracker = tracker
        self.d_max_mm = float(d_max_mm)
        p = model.params
        self.geometry = ArmGeometry(r=p.r, plate_thickness=p.plate_thickness,
                                    protrusion=p.protrusion, outline_margin=p.outline_margin,
                                    clearance=p.clearance)
        self.threshold_mm = p.clearance + settings.margin_mm
        self._factors = _candidate_factors(settings.scales)

    def measured_segments(self, chords: np.ndarray, tip: np.ndarray,
                          eq: Equilibrium) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
        """Segments of the measured arm (FK of its chords) and whether they are trusted."""
        plates, tips = self.model.forward_kinematics(chords, eq.psi)
        ok = np.linalg.norm(tips[:, :3, 3] - tip, axis=1) <= self.settings.fk_tolerance_mm
        return arm_segments(plates, self.geometry), ok

    def distance(self, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
        """Smallest segment-obstacle distance (..., M, 3) segments -> (...), mm."""
        d = segment_box_distance(p0[..., None, :], p1[..., None, :], self.obstacles)
        return d.min(axis=(-2, -1))

    def pick(self, d_cur: np.ndarray, prop: np.ndarray, chords: np.ndarray, tip: np.ndarray,
             S: np.ndarray, eq: Equilibrium, mode: np.ndarray,
             pred: np.ndarray) -> np.ndarray:
        """Pick the first safe candidate per arm (module docstring); fills ``mode``/``pred``.

        Args:
            d_cur: (B, 3) current commands, mm.
            prop: (B, 3) proposed commands (after the caller's limits), mm.
            chords: (B, N, 3) measured chords, mm.
            tip: (B, 3) measured tips, mm.
            S: (B, 3N) the nominal design.
            eq: the nominal equilibria of ``d_cur`` (the tracker's member 0).
            mode: (B,) decisions, updated in place (:mod:`origami_ros.guard.settings` codes).
            pred: (B,) predicted smallest distances, mm, updated in place.

        Returns:
            The commands (B, 3); the predictors' tracked equilibria move to them.
        """
        (m0, m1), trusted = self.measured_segments(chords, tip, eq)
        now = self.distance(m0, m1)                      # measured clearance (B,)
        need = np.minimum(self.threshold_mm, now)         # closer already: do not come closer
        members = []                                      # (factor, model, eq now, segments)
        for k, (factor, model) in enumerate(self.tracker.members):
            e = eq if k == 0 else self.tracker.at(d_cur, S, k)
            members.append((factor, model, e, arm_segments(e.plate_poses, self.geometry)))
        chosen = [Equilibrium(**{f.name: np.array(getattr(e, f.name), copy=True)
                                 for f in fields(Equilibrium)}) for _, _, e, _ in members]
        out = d_cur.copy()
        todo = trusted & np.any(np.abs(prop - d_cur) > 0.0, axis=1)
        mode[~trusted] = UNTRUSTED
        pred[~trusted] = now[~trusted]
        pred[trusted & ~todo] = now[trusted & ~todo]
        step = prop - d_cur
        a = self.settings.approach_factor
        for c, f in enumerate(self._factors):
            idx = np.nonzero(todo)[0]
            if idx.size == 0:
                break
            cand = np.clip(d_cur[idx] + f * step[idx], 0.0, self.d_max_mm)
            dist = np.full(idx.size, np.inf)
            conv = np.ones(idx.size, dtype=bool)
            sols = []
            for factor, model, e, (n0, n1) in members:
                sol = model.solve_batch(cand, S[idx] * factor, start=e[idx])
                c0, c1 = arm_segments(sol.plate_poses, self.geometry)
                dist = np.minimum(dist, self.distance(m0[idx] + (c0 - n0[idx]),
                                                      m1[idx] + (c1 - n1[idx])))
                conv &= sol.converged
                sols.append(sol)
            # an approach may be larger on the real arm than predicted: count it 1 + a times
            ok = conv & (dist - a * np.maximum(now[idx] - dist, 0.0) >= need[idx])
            take = idx[ok]
            out[take] = cand[ok]
            pred[take] = dist[ok]
            if c > 0:
                mode[take] = SHRUNK
            for nom, sol in zip(chosen, sols):
                for fl in fields(Equilibrium):
                    getattr(nom, fl.name)[take] = getattr(sol, fl.name)[ok]
            todo[take] = False
        held = np.nonzero(todo)[0]
        mode[held] = HELD
        pred[held] = now[held]
        for (factor, _, _, _), nom in zip(members, chosen):
            self.tracker.tracked[factor] = nom
        return out
