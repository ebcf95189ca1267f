"""``ForwardModel.follow_rows`` (every path row in one kernel call) against row-by-row solves.

The planner simulates its tendon paths with ``follow_rows`` (issue 25, seventh pass: the rows
followed inside one numba call instead of a Python loop of ``solve_many`` calls). Its results
must be, bit for bit, those of the public API solving each arm's rows one after another
(``solve_batch(row, S, start=previous)``): the final equilibria, the converged flags and the
plate poses of every solved row in row order; rows where an arm does not move are skipped,
and the first row where no arm moves ends the paths.
"""
from dataclasses import fields

import numpy as np
import pytest

from origami_ros.model import ForwardModel

FIELDS = ('command', 'stiffness', 'chords', 'vsj_angles', 'tendon_displacement',
          'face_shortening', 'tendon_tension', 'plate_poses', 'tip_position', 'tip_rotation',
          'energy', 'converged', 'iterations', 'psi', 'mode', 'joint_terms', 'joint_frames')


def _paths(rng, B, K):
    """(B, K, 3) paths from 0 with steps <= 5 mm; arm b stops (repeats its row) after K - b % 6."""
    steps = rng.uniform(-1.0, 5.0, (B, K - 1, 3))
    P = np.concatenate([np.zeros((B, 1, 3)), np.clip(np.cumsum(steps, axis=1), 0.0, 30.0)],
                       axis=1)
    for b in range(B):
        P[b, max(1, K - b % 6):] = P[b, max(1, K - b % 6) - 1]
    return P


def _reference(m, P, S, moving):
    """Each arm's rows solved one after another with solve_batch; plates in row order."""
    B, K = P.shape[:2]
    eqs = [m.solve_batch(P[b:b + 1, 0], S[b:b + 1]) for b in range(B)]
    conv = np.array([bool(e.converged[0]) for e in eqs])
    idx, plates = [], []
    for i in range(1, K):
        if not moving[:, i].any():
            break
        for b in np.nonzero(moving[:, i])[0]:
            eqs[b] = m.solve_batch(P[b:b + 1, i], S[b:b + 1], start=eqs[b])
            conv[b] &= bool(eqs[b].converged[0])
            idx.append(b)
            plates.append(eqs[b].plate_poses[0])
    return eqs, conv, np.array(idx, dtype=int), np.array(plates)


@pytest.mark.parametrize('idle_row', [None, 4])
def test_follow_rows_equals_row_by_row_solves(idle_row):
    rng = np.random.default_rng(3)
    m = ForwardModel(n_modules=5)
    B, K = 18, 9                  # >= SERIAL_BELOW (16): the parallel loop where threads > 1
    P = _paths(rng, B, K)
    S = rng.uniform(0.4, 2.5, (B, 15))
    moving = np.ones((B, K), dtype=bool)
    moving[:, 1:] = np.any(P[:, 1:] != P[:, :-1], axis=2)
    if idle_row is not None:             # nobody moves at this row: the paths end before it
        P[:, idle_row:] = P[:, idle_row - 1:idle_row]
        P[:, idle_row + 1:] += 2.0       # (later rows move again; they must not be solved)
        moving[:, 1:] = np.any(P[:, 1:] != P[:, :-1], axis=2)
        assert not moving[:, idle_row].any() and moving[:, idle_row + 1].all()
    moving_in, P_in = moving.copy(), P.copy()
    start = m.solve_batch(P[:, 0], S)
    rows = []
    fin, conv = m.follow_rows(P, S, moving, start, plates=rows)
    np.testing.assert_array_equal(moving, moving_in)          # the caller's mask is kept
    np.testing.assert_array_equal(P, P_in)                    # and its paths
    eqs, conv_ref, idx_ref, pl_ref = _reference(m, P, S, moving)
    assert len(idx_ref) >= (2 * B if idle_row else 4 * B)    # most arms' rows 1-3; more
    for f in FIELDS:
        want = np.concatenate([np.asarray(getattr(e, f)) for e in eqs])
        np.testing.assert_array_equal(np.asarray(getattr(fin, f)), want, err_msg=f)
    assert {f.name for f in fields(fin)} == set(FIELDS)
    np.testing.assert_array_equal(conv, conv_ref)
    (idx, pl), = rows
    np.testing.assert_array_equal(idx, idx_ref)
    np.testing.assert_array_equal(pl, pl_ref)
    fin2, conv2 = m.follow_rows(P, S, moving, start)          # without plates: the same
    for f in FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(fin2, f)),
                                      np.asarray(getattr(fin, f)), err_msg=f)
    np.testing.assert_array_equal(conv2, conv)


def test_one_arm_keeps_its_path():
    """A batch of one (its row 0 a contiguous view of the paths): the paths stay as they were."""
    m = ForwardModel(n_modules=5)
    P = np.array([[[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [10.0, 2.0, 0.0]]])
    P_in = P.copy()
    S = np.full((1, 15), 1.0)
    moving = np.ones((1, 3), dtype=bool)
    fin, conv = m.follow_rows(P, S, moving, m.solve_batch(P[:, 0], S), plates=[])
    np.testing.assert_array_equal(P, P_in)
    np.testing.assert_array_equal(fin.command, P_in[:, -1])
    ref = m.solve_batch(P[:, 2], S, start=m.solve_batch(P[:, 1], S, start=m.solve_batch(
        P[:, 0], S)))
    np.testing.assert_array_equal(fin.tip_position, ref.tip_position)
    assert conv[0]
