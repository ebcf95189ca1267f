"""The planner's path simulation as before the seventh pass (issue 25), for A/Bs and checks.

:func:`follow_rows_loop` is ``ForwardModel.follow_rows`` as it was (a Python loop over the
rows, one ``solve_many`` and one ``poses_many`` call per row) and
:func:`arm_min_distance_numpy` is ``clearance_kernels.arm_min_distance`` with its segments
from the numpy ``collision.arm_segments`` (as before). :func:`use_before` /
:func:`use_after` switch ``simulate_paths`` between them and what ships.
"""
from __future__ import annotations

import numpy as np

import origami_ros.design.tendon_paths as tendon_paths
from origami_ros.envs import clearance_kernels as ck
from origami_ros.envs.boxes import box_arrays, box_world_bounds
from origami_ros.envs.collision import ArmGeometry, arm_segments
from origami_ros.model import Equilibrium
from origami_ros.model.forward import F_LEN, ForwardModel, batch_threads
from origami_ros.model.kinematics import poses_many
from origami_ros.model.solver import Outcome, State, chunks, solve_many

SHIPPED_FOLLOW = ForwardModel.follow_rows
SHIPPED_CLEARANCE = tendon_paths.arm_min_distance


def follow_rows_loop(self: ForwardModel, paths: np.ndarray, S: np.ndarray, moving: np.ndarray,
                     start: Equilibrium, plates: list | None = None
                     ) -> tuple[Equilibrium, np.ndarray]:
    """``ForwardModel.follow_rows`` before the seventh pass (main at 06:03, 2026-12-25)."""
    B, K = paths.shape[:2]
    S = np.atleast_2d(np.asarray(S, dtype=np.float64))
    b = np.array(start.chords, dtype=np.float64)
    psi = np.array(start.psi, dtype=np.float64)
    T = np.array(start.tendon_tension, dtype=np.float64)
    mode = np.array(start.mode, dtype=np.int64)
    lin = self._terms(np.array(start.joint_terms, dtype=np.float64))
    frm = self._terms(np.array(start.joint_frames, dtype=np.float64), F_LEN)
    conv = np.array(start.converged, dtype=bool)
    d_now = paths[:, 0].copy()
    s = np.ascontiguousarray(S.reshape(B, self.n, 3))
    last = Outcome(conv.copy(), np.array(start.iterations, np.int64),
                   np.array(start.energy, dtype=np.float64), np.zeros((B, 3), np.int64))
    for i in range(1, K):
        idx = np.nonzero(moving[:, i])[0]
        if idx.size == 0:
            break
        st = State(b, psi, T, mode, lin, frm) if idx.size == B else State(
            b[idx], psi[idx], T[idx], mode[idx], lin[idx], frm[idx])
        out = Outcome(np.zeros(idx.size, dtype=np.bool_),
                      np.zeros(idx.size, dtype=np.int64), np.zeros(idx.size),
                      np.zeros((idx.size, 3), dtype=np.int64))
        d_to = np.ascontiguousarray(paths[idx, i])
        with batch_threads(idx.size) as threads:        # as solve_batch
            solve_many(st, d_now[idx], d_to, s[idx], self._arm_rows, out,
                       chunks(idx.size, threads))
            if plates is not None:
                pl = np.zeros((idx.size, self.n + 1, 4, 4))
                poses_many(st.b, st.psi, self._arm, pl, np.zeros((idx.size, 4, 4)))
        if idx.size < B:                # the whole batch was solved in place
            b[idx], psi[idx], T[idx], mode[idx], lin[idx], frm[idx] = st
        d_now[idx] = d_to
        for f in range(3):
            last[f][idx] = out[f]
        conv[idx] &= out.converged
        if plates is not None:
            plates.append((idx, pl))
    return self._result(d_now, S.copy(), b, psi, T, mode, lin, frm, last), conv


def arm_min_distance_numpy(plate_poses: np.ndarray, obstacles: object,
                           geometry: ArmGeometry | None = None) -> np.ndarray:
    """``arm_min_distance`` before the seventh pass: segments by the numpy ``arm_segments``."""
    rows = np.ascontiguousarray(box_arrays(obstacles), dtype=np.float64)
    p0, p1 = arm_segments(plate_poses, geometry)
    lead = p0.shape[:-2]
    if rows.shape[0] == 0:
        return np.full(lead, np.inf)
    lo, hi = box_world_bounds(rows)
    p0 = np.ascontiguousarray(p0.reshape((-1,) + p0.shape[-2:]))
    p1 = np.ascontiguousarray(p1.reshape((-1,) + p1.shape[-2:]))
    out = np.empty(p0.shape[0])
    ck._min_distance(p0, p1, rows, np.ascontiguousarray(lo, dtype=np.float64),
                     np.ascontiguousarray(hi, dtype=np.float64), out)
    return out.reshape(lead)


def use_before() -> None:
    """``simulate_paths`` as before the seventh pass."""
    ForwardModel.follow_rows = follow_rows_loop
    tendon_paths.arm_min_distance = arm_min_distance_numpy


def use_after() -> None:
    """``simulate_paths`` as shipped."""
    ForwardModel.follow_rows = SHIPPED_FOLLOW
    tendon_paths.arm_min_distance = SHIPPED_CLEARANCE
