"""The B arms' solver state, advanced in place step after step (:class:`ReachCore`'s solve).

:class:`~origami_ros.envs.core.ReachCore` used to call ``ForwardModel.solve_batch(D, S,
start=previous)`` at every step. Around the kernel, each call validated its inputs, copied the
start equilibrium's six arrays twice (a copy, then ``astype``), tiled the per-arm parameters
again, and packed a complete :class:`~origami_ros.model.Equilibrium` (VSJ angles, face
shortening, tip rotation, copies of the command and design) that the env did not read: ~30 %
of the env's step time outside the kernels (docs/performance.md, training). :class:`WarmBatch`
keeps the state the kernel updates in place (the arrays ``solve_batch`` would have copied from
the previous equilibrium), calls the same kernel on it (``solve_many``, with one parameter row
or per-arm rows of force limit and ``kappa``) and computes only the plate and tip poses
(``poses_many``, as ``solve_batch`` does). :meth:`WarmBatch.equilibrium` packs the full
result, with ``solve_batch``'s formulas, only when someone asks (an evaluation's tip, a guard's
chords). The same numbers, bit for bit: ``test/unit/test_warm_batch.py`` runs it beside
``solve_batch`` over many randomised steps and resets.

Inputs are the caller's to keep in range (``ReachCore`` clips the commands to ``[0, d_max]``
and validates designs when they are set); :meth:`WarmBatch.solve` still refuses non-finite
commands or parameters with a clear error, never solving on NaN.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .forward import Equilibrium, batch_threads
from .kinematics import poses_many
from .layout import F_LEN, K_LEN, P_FL, P_KAPPA
from .solver import Outcome, State, chunks, solve_many

if TYPE_CHECKING:
    from origami_ros.model import ForwardModel


class WarmBatch:
    """Solver state of B arms of ``n`` modules, warm-started from the previous step in place.

    Attributes (views the caller must not write; valid until the next :meth:`solve`/:meth:`load`):
        chords: (B, n, 3) mm; ``tip_position``: (B, 3) mm; ``plate_poses``: (B, n+1, 4, 4);
        ``converged``: (B,) bool of the last solve (or of the equilibrium loaded).
    """

    def __init__(self, B: int, n: int):
        self.B, self.n = int(B), int(n)
        B, n = self.B, self.n
        self.chords = np.zeros((B, n, 3))
        self.psi = np.zeros((B, n, 3))
        self.tension = np.zeros((B, 3))
        self.mode = np.zeros((B, 3), dtype=np.int64)
        self.lin = np.zeros((B, n, K_LEN))
        self.frm = np.zeros((B, n, F_LEN))
        self.command = np.zeros((B, 3))         # the displacements the state is the solve of
        self.stiffness = np.zeros((B, 3 * n))   # the design it was solved with
        self.plate_poses = np.zeros((B, n + 1, 4, 4))
        self.tip_pose = np.zeros((B, 4, 4))
        self.tip_position = np.zeros((B, 3))
        self.tip_rotation = np.zeros((B, 3, 3))
        self.out = Outcome(np.zeros(B, dtype=np.bool_), np.zeros(B, dtype=np.int64),
                           np.zeros(B), np.zeros((B, 3), dtype=np.int64))
        self.converged, self.iterations, self.energy = (np.zeros(B, dtype=np.bool_),
                                                        np.zeros(B, dtype=np.int64), np.zeros(B))
        self._state = State(self.chords, self.psi, self.tension, self.mode, self.lin, self.frm)
        self._prm: np.ndarray | None = None     # the per-arm parameter rows (B, N_PARAMS)
        self._prm_src: np.ndarray | None = None
        self._s = np.zeros((B, n, 3))
        self._eq: Equilibrium | None = None     # the packed result, built on demand

    def load(self, idx: np.ndarray, eq: Equilibrium) -> None:
        """Set arms ``idx`` to the (batched, ``len(idx)`` rows) equilibrium ``eq``.

        The state a ``solve_batch(..., start=eq)`` would start from (its chords, angles,
        tensions, modes, joint terms and command), and the poses and outcome ``eq`` reports.
        """
        self.chords[idx] = eq.chords
        self.psi[idx] = eq.psi
        self.tension[idx] = eq.tendon_tension
        self.mode[idx] = eq.mode
        terms = np.asarray(eq.joint_terms, dtype=np.float64)
        self.lin[idx] = terms if terms.shape[-1] == K_LEN else 0.0   # as the model's _terms
        frames = np.asarray(eq.joint_frames, dtype=np.float64)
        self.frm[idx] = frames if frames.shape[-1] == F_LEN else 0.0
        self.command[idx] = eq.command
        self.stiffness[idx] = eq.stiffness
        self.plate_poses[idx] = eq.plate_poses
        self.tip_position[idx] = eq.tip_position
        self.tip_rotation[idx] = eq.tip_rotation
        self.converged[idx] = eq.converged
        self.iterations[idx] = eq.iterations
        self.energy[idx] = eq.energy
        self._eq = None

    def solve(self, model: ForwardModel, D: np.ndarray, S: np.ndarray,
              force_limit: np.ndarray | None = None, kappa: np.ndarray | None = None) -> None:
        """Every arm's equilibrium at D (B, 3) mm with design S (B, 3N), from its state.

        The solve of ``model.solve_batch(D, S, start=<the state as an Equilibrium>,
        force_limit=..., kappa=...)`` (per-arm force limits and joint stiffnesses (B,), or
        None: the model's), in place.

        Raises:
            ValueError: a command, design or per-arm parameter is not finite (or a
                parameter not positive).
        """
        if not (np.isfinite(D).all() and np.isfinite(S).all()):
            raise ValueError('WarmBatch.solve: D and S must be finite (tendon displacements, '
                             'mm; stiffnesses)')
        arm = model.arm
        if force_limit is not None or kappa is not None:
            if self._prm_src is not arm.prm:
                self._prm = np.tile(arm.prm, (self.B, 1))
                self._prm_src = arm.prm
            prm = self._prm
            for col, val in ((P_FL, force_limit), (P_KAPPA, kappa)):
                if val is not None:
                    if not (np.isfinite(val).all() and np.min(val) > 0.0):
                        raise ValueError('per-arm force_limit / kappa must be finite and '
                                         'positive')
                    prm[:, col] = val
            arm = arm._replace(prm=prm)
        else:
            arm = arm._replace(prm=arm.prm[None, :])    # one parameter row for all arms
        self._s[:] = S.reshape(self._s.shape)
        self.out.stats[:] = 0
        with batch_threads(self.B) as threads:      # as solve_batch
            solve_many(self._state, self.command, D, self._s, arm, self.out,
                       chunks(self.B, threads))
            poses_many(self.chords, self.psi, model.arm, self.plate_poses, self.tip_pose)
        self.command[:] = D
        self.stiffness[:] = S
        self.tip_position[:] = self.tip_pose[:, :3, 3]
        self.tip_rotation[:] = self.tip_pose[:, :3, :3]
        self.converged[:] = self.out.converged
        self.iterations[:] = self.out.iterations
        self.energy[:] = self.out.energy
        self._eq = None

    def equilibrium(self, model: ForwardModel) -> Equilibrium:
        """The state as ``solve_batch`` would have returned it (``model``: for ``b_ini``).

        Fresh arrays, cached until the next :meth:`solve` or :meth:`load`.
        """
        if self._eq is None:
            p = model.params
            b = self.chords.copy()
            D = self.command.copy()
            x = np.clip(b / p.b_ini, -1.0, 1.0)
            self._eq = Equilibrium(
                command=D, stiffness=self.stiffness.copy(), chords=b,
                vsj_angles=2.0 * np.arccos(x),
                tendon_displacement=np.minimum(D, self.n * p.b_ini - b.sum(axis=1)),
                face_shortening=self.n * p.b_ini - b.sum(axis=1),
                tendon_tension=self.tension.copy(), plate_poses=self.plate_poses.copy(),
                tip_position=self.tip_position.copy(), tip_rotation=self.tip_rotation.copy(),
                energy=self.energy.copy(), converged=self.converged.copy(),
                iterations=self.iterations.copy(), psi=self.psi.copy(), mode=self.mode.copy(),
                joint_terms=self.lin.copy(), joint_frames=self.frm.copy())
        return self._eq
