"""Public forward model: :class:`ForwardModel` and :class:`Equilibrium`.

    fm = ForwardModel(n_modules=5)            # parameters from config/model.yaml, overridable
    eq = fm.solve(D, S, start=None)           # D (3,) mm, S (3N,)
    batch = fm.solve_batch(D, S, start=None)  # D (B,3), S (B,3N)

A solve follows the quasi-static branch from ``start`` (an earlier equilibrium; the straight
arm when None) along the straight path of displacements to ``D``. ``solve`` is
``solve_batch`` on a batch of one, so both give the same answers. This class is the one public,
validating wrapper of the numba kernels: :mod:`~origami_ros.model.kinematics` (module FK and
its Jacobian), :mod:`~origami_ros.model.energy` (energy, gradient, Hessian),
:mod:`~origami_ros.model.solver` (active-set Newton, continuation) and
:mod:`~origami_ros.model.layout` (the packed arrays they share).

Choices the spec leaves open (documented here, where the next person looks):
- Stiffness may differ from the start equilibrium's: the start is then only the initial
  shape; the new equilibrium is reached from it at the target displacement path.
- A non-converged solve returns the last accepted iterate (finite, constraint-satisfying
  chords) with ``converged=False``; nothing is ever NaN.
- Tendon tension of a face whose chords are all straight is the smallest consistent value
  (0 for a slack tendon), as the spec asks.
- ``tendon_displacement`` is what the motor achieved, ``d - u``: the command unless it stalled.
  A slack tendon's face can be shortened further by the other tendons' bending; that length is
  ``face_shortening`` (``N b_ini - sum_j b_k^j``, the spec's expression for a stalled motor).
"""
from __future__ import annotations

from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, fields, replace
from typing import Any

import numba
import numpy as np
import numpy.typing as npt

from .energy import arm_energy
from .kinematics import poses_many
from .layout import F_LEN, K_LEN, P_FL, P_KAPPA, Arm, pack_arm, rest_angles
from .params import ModelParams
from .solver import TAUT, Outcome, State, chunks, follow_many, solve_many

SERIAL_BELOW = 16   # batches smaller than this are solved on one thread (see solve_batch)


@contextmanager
def batch_threads(batch: int) -> Iterator[int]:
    """Numba's thread count for a batch loop over ``batch`` arms, restored afterwards.

    Small batches (fewer than :data:`SERIAL_BELOW` arms) run on one numba thread: waking the
    parallel workers costs more than the solve (~0.2 ms against up to 5 ms per call on a loaded
    2-core machine). numba's thread count is per calling thread, so other threads keep theirs.
    A batch that keeps the count asks numba nothing more.

    Yields:
        The thread count the loop runs on (the ``chunks`` of its kernel call).
    """
    prev = numba.get_num_threads()
    if batch >= SERIAL_BELOW or prev == 1:
        yield prev
        return
    numba.set_num_threads(1)
    try:
        yield 1
    finally:
        numba.set_num_threads(prev)


@dataclass
class Equilibrium:
    """Result of a solve. Batched results have a leading batch axis on every array.

    Attributes (single solve shapes):
        command: (3,) commanded tendon displacements, mm.
        stiffness: (3N,) VSJ stiffness the equilibrium was solved with.
        chords: (N, 3) chord of every diagonal, mm (module j, face k).
        vsj_angles: (N, 3) VSJ fold ``gamma = 2 arccos(b / b_ini)``, rad.
        tendon_displacement: (3,) displacement the motor achieved, ``d - u`` (mm): the command,
            or less when the motor stalled (then it equals ``face_shortening``).
        face_shortening: (3,) ``N b_ini - sum_j b_k^j`` (mm); exceeds ``tendon_displacement``
            only for a slack tendon whose face the other tendons shortened.
        tendon_tension: (3,) tendon tension (constraint multiplier), model units per mm.
        plate_poses: (N+1, 4, 4) world pose of each plate's bottom-face centre, base first.
        tip_position: (3,) mm; tip_rotation: (3, 3).
        energy: potential energy (model units); converged: bool; iterations: int.
        psi, mode, joint_terms: solver state for warm starts (FK circle angles (N, 3); tendon
            modes (3,); the joint terms at these chords with the key they belong to
            (N, K_LEN, :mod:`~origami_ros.model.layout`): a solve started here takes its start
            point's FK, energy and gradient from them while chords, angles and parameters still
            match, the same numbers it would compute).
        joint_frames: (N, F_LEN) solver state too: each module's circle points and top frame
            at these chords and angles with their key (:mod:`~origami_ros.model.layout`,
            ``F_*``), which a solve started here takes for its first Hessian (the same numbers).
    """

    command: np.ndarray
    stiffness: np.ndarray
    chords: np.ndarray
    vsj_angles: np.ndarray
    tendon_displacement: np.ndarray
    face_shortening: np.ndarray
    tendon_tension: np.ndarray
    plate_poses: np.ndarray
    tip_position: np.ndarray
    tip_rotation: np.ndarray
    energy: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    psi: np.ndarray
    mode: np.ndarray
    joint_terms: np.ndarray
    joint_frames: np.ndarray

    @property
    def batched(self) -> bool:
        """Whether this holds a batch (a leading batch axis on every array)."""
        return self.chords.ndim == 3

    def __len__(self) -> int:
        if not self.batched:
            raise TypeError('a single Equilibrium has no length')
        return self.chords.shape[0]

    def __getitem__(self, i: int | slice | np.ndarray) -> Equilibrium:
        """Select one (int) or several (slice / index array) equilibria of a batch."""
        if not self.batched:
            raise TypeError('a single Equilibrium cannot be indexed')
        out = {f.name: getattr(self, f.name)[i] for f in fields(self)}
        for k in ('energy', 'converged', 'iterations'):
            if np.ndim(out[k]) == 0:
                out[k] = out[k].item()
        return Equilibrium(**out)

    @staticmethod
    def stack(items: Iterable[Equilibrium]) -> Equilibrium:
        """Batch several single equilibria."""
        return Equilibrium(**{f.name: np.stack([np.asarray(getattr(e, f.name)) for e in items])
                              for f in fields(Equilibrium)})


class ForwardModel:
    """Equilibrium shape of an N-module origami arm (docs/spec/model.md).

    Args:
        n_modules: number of modules N (>= 1).
        params: a :class:`ModelParams`; default from ``config/model.yaml``.
        **overrides: individual parameter overrides, e.g. ``force_limit=0.2``.
    """

    def __init__(self, n_modules: int = 5, params: ModelParams | None = None,
                 **overrides: Any):
        if int(n_modules) != n_modules or n_modules < 1:
            raise ValueError(f'n_modules must be a positive integer, got {n_modules!r}')
        self.n = int(n_modules)
        if params is None:
            params = ModelParams.from_config(**overrides)
        elif overrides:
            params = replace(params, **overrides)
        self.params = params
        self._arm = pack_arm(params, self.n)          # packed constants of the kernels
        # the same with prm as one row, as solve_many takes it (per-arm parameters: B rows)
        self._arm_rows = self._arm._replace(prm=self._arm.prm[None, :])
        self._psi_rest = rest_angles(self._arm)
        self._b_ini = params.b_ini                    # a computed property of the parameters

    # ------------------------------------------------------------------ validation
    @property
    def n_stiffness(self) -> int:
        """Number of VSJ stiffnesses, 3N."""
        return 3 * self.n

    @property
    def arm(self) -> Arm:
        """The packed constants the numba kernels take, ``(tabs, chir, prm)``.

        What :func:`~origami_ros.model.layout.pack_arm` packs, for code that calls the kernels
        directly (:mod:`origami_ros.model.sensitivity`, the tests of the kernels).
        """
        return self._arm

    def forward_kinematics(self, chords: npt.ArrayLike,
                           psi: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Plate and tip poses of a batch of chords (no equilibrium solve).

        Args:
            chords: (B, N, 3) chords, mm.
            psi: (B, N, 3) FK circle angles to start from (an equilibrium's ``psi`` near the
                chords).

        Returns:
            ``(plate_poses (B, N+1, 4, 4), tip poses (B, 4, 4))``, mm.
        """
        b = np.ascontiguousarray(chords, dtype=np.float64)
        B = b.shape[0]
        plates = np.zeros((B, self.n + 1, 4, 4))
        tips = np.zeros((B, 4, 4))
        with batch_threads(B):
            poses_many(b, np.ascontiguousarray(psi, dtype=np.float64), self._arm, plates, tips)
        return plates, tips

    def _check(self, D: npt.ArrayLike, S: npt.ArrayLike, batched: bool):
        p = self.params
        D = np.asarray(D, dtype=np.float64)
        S = np.asarray(S, dtype=np.float64)
        nd = 2 if batched else 1
        if D.ndim != nd or D.shape[-1] != 3:
            want = '(B, 3)' if batched else '(3,)'
            raise ValueError(f'D must have shape {want} (tendon displacements, mm), '
                             f'got {D.shape}')
        if S.ndim != nd or S.shape[-1] != self.n_stiffness:
            want = f'(B, {self.n_stiffness})' if batched else f'({self.n_stiffness},)'
            raise ValueError(f'S must have shape {want} (3 stiffnesses per module, '
                             f'{self.n} modules), got {S.shape}')
        if batched and D.shape[0] != S.shape[0]:
            raise ValueError(f'D and S batch sizes differ: {D.shape[0]} vs {S.shape[0]}')
        # one min and max per array: NaN propagates into both, an infinity is one of them
        d_lo, d_hi = (D.min(), D.max()) if D.size else (0.0, 0.0)
        s_lo, s_hi = S.min(), S.max()
        if not (np.isfinite(d_lo) and np.isfinite(d_hi)):
            raise ValueError(f'D contains NaN or infinity; allowed range is [0, {p.d_max:g}] mm')
        if not (np.isfinite(s_lo) and np.isfinite(s_hi)):
            raise ValueError(f'S contains NaN or infinity; allowed range is '
                             f'[{p.s_min:g}, {p.s_max:g}]')
        if d_lo < 0.0 or d_hi > p.d_max:
            raise ValueError(f'D must lie in [0, {p.d_max:g}] mm, got values in '
                             f'[{d_lo:g}, {d_hi:g}]')
        if s_lo < p.s_min or s_hi > p.s_max:
            raise ValueError(f'S must lie in [{p.s_min:g}, {p.s_max:g}], got values in '
                             f'[{s_lo:g}, {s_hi:g}]')
        return D, S

    # ------------------------------------------------------------------ solving
    def straight_state(self, B: int) -> tuple[np.ndarray, ...]:
        """Straight-arm solver state, batch of B: ``(b, psi, T, mode, lin, frm, d_from)``."""
        p = self.params
        b = np.full((B, self.n, 3), p.b_ini)
        psi = np.broadcast_to(self._psi_rest, (B, self.n, 3)).copy()
        T = np.zeros((B, 3))
        mode = np.full((B, 3), TAUT, dtype=np.int64)
        lin = np.zeros((B, self.n, K_LEN))
        frm = np.zeros((B, self.n, F_LEN))
        d_from = np.zeros((B, 3))
        return b, psi, T, mode, lin, frm, d_from

    def _start_state(self, start: Equilibrium | None, B: int):
        if start is None:
            return self.straight_state(B)
        if not isinstance(start, Equilibrium):
            raise ValueError('start must be an Equilibrium returned by solve/solve_batch, or None')
        if start.chords.shape[-2:] != (self.n, 3):
            raise ValueError(f'start is an equilibrium of a {start.chords.shape[-2]}-module arm, '
                             f'this model has {self.n}')

        def rep(x: npt.ArrayLike, dtype: type = np.float64) -> np.ndarray:
            """A C-contiguous copy of ``x`` with a batch axis of B (the solver writes into it)."""
            x = np.asarray(x)
            if start.batched:
                if x.shape[0] != B:
                    raise ValueError(f'start has batch size {x.shape[0]}, expected {B}')
            else:
                x = np.broadcast_to(x, (B,) + x.shape)
            return np.array(x, dtype=dtype, order='C')
        return (rep(start.chords), rep(start.psi), rep(start.tendon_tension),
                rep(start.mode, np.int64), self._terms(rep(start.joint_terms)),
                self._terms(rep(start.joint_frames), F_LEN), rep(start.command))

    @staticmethod
    def _terms(x: npt.ArrayLike, width: int = K_LEN) -> np.ndarray:
        """A start's carried joint terms (or frames, ``width`` F_LEN) as the kernels take them.

        None (zeros) where malformed.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1] != width:
            return np.zeros(x.shape[:-1] + (width,))
        return np.ascontiguousarray(x)

    def solve_batch(self, D: npt.ArrayLike, S: npt.ArrayLike, start: Equilibrium | None = None,
                    force_limit: npt.ArrayLike | None = None,
                    kappa: npt.ArrayLike | None = None) -> Equilibrium:
        """Equilibria of a batch: D (B, 3) mm, S (B, 3N); ``start`` single or batch of B.

        ``force_limit`` and ``kappa``: optional per-arm values (B,) that replace the model's
        (domain randomisation: each simulated arm has its own force limit / joint stiffness).
        """
        D, S = self._check(D, S, batched=True)
        B = D.shape[0]
        arm = self._arm
        if force_limit is not None or kappa is not None:
            prm = np.tile(arm.prm, (B, 1))
            for idx, val in ((P_FL, force_limit), (P_KAPPA, kappa)):
                if val is not None:
                    v = np.broadcast_to(np.asarray(val, dtype=np.float64), (B,))
                    if not np.all(np.isfinite(v)) or v.min() <= 0.0:
                        raise ValueError('per-arm force_limit / kappa must be finite and positive')
                    prm[:, idx] = v
            arm = arm._replace(prm=prm)
        b, psi, T, mode, lin, frm, d_from = self._start_state(start, B)
        s = np.ascontiguousarray(S.reshape(B, self.n, 3))
        out = Outcome(np.zeros(B, dtype=np.bool_), np.zeros(B, dtype=np.int64), np.zeros(B),
                      np.zeros((B, 3), dtype=np.int64))
        self.last_stats = out.stats
        with batch_threads(B) as threads:
            if arm.prm.ndim == 1:               # one parameter row for all arms
                arm = self._arm_rows
            solve_many(State(b, psi, T, mode, lin, frm), d_from, np.ascontiguousarray(D), s, arm,
                       out, chunks(B, threads))
            return self._result(D, S, b, psi, T, mode, lin, frm, out)

    def solve(self, D: npt.ArrayLike, S: npt.ArrayLike,
              start: Equilibrium | None = None) -> Equilibrium:
        """Equilibrium for displacements D (3,) mm and stiffnesses S (3N,)."""
        D, S = self._check(D, S, batched=False)
        if start is not None and isinstance(start, Equilibrium) and start.batched:
            raise ValueError('solve() takes a single start equilibrium; '
                             'use solve_batch for batches')
        return self.solve_batch(D[None], S[None], start=start)[0]

    def follow_rows(self, paths: np.ndarray, S: np.ndarray, moving: np.ndarray,
                    start: Equilibrium, plates: list | None = None
                    ) -> tuple[Equilibrium, np.ndarray]:
        """Follow tendon paths row after row from ``start`` (their row 0's equilibria).

        The same solves as ``solve_batch(paths[:, i], S, start=previous)`` for i = 1..K-1 (each
        arm from its previous row's chords, angles, tensions, modes and carried joint terms,
        ``d_from`` its previous command), on the solver's state without building an
        :class:`Equilibrium` per row, all rows in one kernel call
        (:func:`~origami_ros.model.solver.follow_many`; a Python loop over the rows cost ~20 %
        of a planner path's time). Rows where ``moving[b, i]`` is false are not solved (a
        repeated command's equilibrium is the one already found), and the first row where no
        arm moves ends it.
        Validation of ``paths`` is the caller's (``solve_batch``'s checks of every row).

        Args:
            paths: (B, K, 3) tendon displacements, mm.
            S: (B, 3N) stiffnesses.
            moving: (B, K) bool, which arm's row i is solved.
            start: the equilibria at ``paths[:, 0]`` (batch B).
            plates: when a list, one ``(arm indices, plate poses (m, N+1, 4, 4))`` of the solved
                rows (row 1's arms in order, then row 2's, ...) is appended to it (for a
                collision check of every row).

        Returns:
            ``(final, converged)``: every arm's last solve's equilibrium, and (B,) whether
            ``start`` and every solve of that arm converged.
        """
        B, K = paths.shape[:2]
        S = np.atleast_2d(np.asarray(S, dtype=np.float64))
        b = np.array(start.chords, dtype=np.float64)
        psi = np.array(start.psi, dtype=np.float64)
        T = np.array(start.tendon_tension, dtype=np.float64)
        mode = np.array(start.mode, dtype=np.int64)
        lin = self._terms(np.array(start.joint_terms, dtype=np.float64))
        frm = self._terms(np.array(start.joint_frames, dtype=np.float64), F_LEN)
        conv = np.array(start.converged, dtype=bool)
        d_now = np.array(paths[:, 0], dtype=np.float64, order='C')   # a copy: written
        s = np.ascontiguousarray(S.reshape(B, self.n, 3))
        last = Outcome(conv.copy(), np.array(start.iterations, np.int64),
                       np.array(start.energy, dtype=np.float64), np.zeros((B, 3), np.int64))
        moving = np.asarray(moving, dtype=bool)
        idle = np.nonzero(~moving[:, 1:].any(axis=0))[0]
        K = int(idle[0]) + 1 if idle.size else K        # the first row where no arm moves ends it
        if K > 1:
            mv = np.array(moving[:, :K], dtype=bool, order='C')     # a copy (row 0 off)
            mv[:, 0] = False
            # the plate poses in the order of the rows (row 1's arms, row 2's, ...)
            order = mv.T.reshape(-1)
            pos = np.zeros((K, B), dtype=np.int64)
            pos.reshape(-1)[order] = np.arange(int(order.sum()))
            n_pl = int(order.sum()) if plates is not None else 0
            pl = np.zeros((n_pl, self.n + 1, 4, 4))
            with batch_threads(B) as threads:        # one kernel call for every row
                follow_many(State(b, psi, T, mode, lin, frm), d_now,
                            np.ascontiguousarray(paths[:, :K], dtype=np.float64), mv, s,
                            self._arm_rows, last, conv, np.ascontiguousarray(pos.T), pl,
                            chunks(B, threads))
            if plates is not None:
                plates.append((np.nonzero(order)[0] % B, pl))
        return self._result(d_now, S.copy(), b, psi, T, mode, lin, frm, last), conv

    def _result(self, D: np.ndarray, S: np.ndarray, b: np.ndarray, psi: np.ndarray,
                T: np.ndarray, mode: np.ndarray, lin: np.ndarray, frm: np.ndarray,
                out: Outcome) -> Equilibrium:
        B = b.shape[0]
        plates = np.zeros((B, self.n + 1, 4, 4))
        tip = np.zeros((B, 4, 4))
        poses_many(b, psi, self._arm, plates, tip)
        b_ini = self._b_ini
        face = b[:, 0].copy()           # sum over the modules, in order (as b.sum(axis=1))
        for j in range(1, self.n):
            face += b[:, j]
        np.subtract(self.n * b_ini, face, out=face)
        x = np.clip(b / b_ini, -1.0, 1.0)
        return Equilibrium(
            command=D.copy(), stiffness=S.copy(), chords=b, vsj_angles=2.0 * np.arccos(x),
            tendon_displacement=np.minimum(D, face), face_shortening=face, tendon_tension=T,
            plate_poses=plates, tip_position=tip[:, :3, 3].copy(),
            tip_rotation=tip[:, :3, :3].copy(), energy=out.energy, converged=out.converged,
            iterations=out.iterations, psi=psi, mode=mode, joint_terms=lin, joint_frames=frm)

    def energy(self, chords: npt.ArrayLike, S: npt.ArrayLike,
               psi: npt.ArrayLike | None = None) -> float:
        """Potential energy at given chords (N, 3) and stiffness (3N,), without solving.

        The module FK is warm-started from ``psi`` (an equilibrium's ``psi``; the rest shape when
        None), so chords far from that shape may follow another assembly mode or fail: a failed
        FK raises ``ValueError``. Used to check optimality from outside the solver.
        """
        b = np.ascontiguousarray(np.asarray(chords, dtype=np.float64).reshape(self.n, 3))
        s = np.ascontiguousarray(np.asarray(S, dtype=np.float64).reshape(self.n, 3))
        ps = (self._psi_rest if psi is None else np.asarray(psi, dtype=np.float64)).copy()
        ok, e = arm_energy(b, ps, s, self._arm)
        if not ok:
            raise ValueError('forward kinematics failed for these chords')
        return float(e)

    def straight(self, S: npt.ArrayLike | None = None) -> Equilibrium:
        """The straight arm at D = 0 (stiffness S, default all s_max)."""
        if S is None:
            S = np.full(self.n_stiffness, self.params.s_max)
        return self.solve(np.zeros(3), S)
