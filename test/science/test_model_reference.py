"""The fast forward model against the independent slow reference solver (``reference_solver.py``).

The reference shares nothing with ``origami_ros.model``: it takes every module's top-plate pose as
unknowns (vertical links as equality constraints), solves the whole problem with scipy's SLSQP and
recovers the tensions from stationarity. The first group of tests checks the reference on its own
(spec invariants, derivatives, symmetry, tension = dV/dd); the second compares the fast model with
it on 26 fixed random cases (4 and 5 modules, force limit binding and not, slack tendons) plus
warm-started continuations.

Tolerances: tip 0.05 mm (the issue's requirement); chords, plate positions and achieved
displacements 0.05 mm (the same length scale); tensions 5e-4 model units/mm (1/300 of F_l);
orientations 1e-3. Both solvers converge far tighter than this (typically 1e-6 mm).
"""
import math
import os
import sys

import numpy as np
import pytest

from origami_ros.model import ForwardModel

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))   # whatever pytest's import mode
from reference_solver import (
    A_VERT,
    B_INI,
    B_MIN,
    F_LIMIT,
    ReferenceModel,
    fold_sq,
    reference_solve,
)

SEED = 20240611
TIP_TOL = 0.05          # mm
LEN_TOL = 0.05          # mm: chords, plate positions, achieved displacements
TENSION_TOL = 5e-4      # model units per mm
ROT_TOL = 1e-3


def make_cases(seed=SEED):
    """Return 26 designs and commands.

    For 4 and 5 modules, 4 each of

    * 'moderate': mixed soft (0.4..1.2) / stiff (1.7..2.5) VSJs, every d_k <= 20 mm;
    * 'large': the same mixture, one tendon pulled 60..140 mm, the others <= 40 mm;
    * 'uniform': stiffness uniform in [0.4, 2.5], displacements as 'large'.

    Then one tendon is set to 0 (sometimes the long one). Whether a motor stalls is read from the
    reference, and the set is checked to hold both kinds for either arm length. Then two 'slack'
    cases (soft arms, two tendons pulled 90..120 mm) in which the face of the third, slack tendon
    is shortened all the same.
    """
    rng = np.random.default_rng(seed)
    cases = []
    for n in (4, 5):
        for i in range(12):
            kind = ('moderate', 'large', 'uniform')[i % 3]
            if kind == 'uniform':
                S = rng.uniform(0.4, 2.5, 3 * n)
            else:
                soft = rng.random(3 * n) < 0.5
                S = np.where(soft, rng.uniform(0.4, 1.2, 3 * n), rng.uniform(1.7, 2.5, 3 * n))
            if kind == 'moderate':
                D = rng.uniform(0.0, 20.0, 3)
            else:
                D = rng.uniform(0.0, 40.0, 3)
                D[rng.integers(3)] = rng.uniform(60.0, 140.0)
            D[rng.integers(3)] = 0.0
            cases.append((n, kind, D, S))
    # two soft arms pulled hard on two tendons: the third face is shortened with its tendon slack
    for n, D in ((4, [90.0, 90.0, 0.0]), (5, [120.0, 80.0, 0.0])):
        cases.append((n, 'slack', np.array(D), rng.uniform(0.4, 0.7, 3 * n)))
    return cases


CASES = make_cases()
CASE_IDS = [f'{i:02d}-N{n}-{kind}' for i, (n, kind, _, _) in enumerate(CASES)]

# (design index in CASES, first command, second command): warm-started continuation D1 -> D2
# The last one releases tendon 1 completely while tendon 2 stays stalled: face 1 ends all straight
# with d_1 = 0, where the spec asks for the smallest consistent tension, 0.
WARM = [(1, np.array([10.0, 0.0, 25.0]), np.array([4.0, 12.0, 30.0])),
        (13, np.array([15.0, 70.0, 0.0]), np.array([20.0, 40.0, 5.0])),
        (23, np.array([30.0, 0.0, 20.0]), np.array([12.0, 6.0, 18.0])),
        (23, np.array([20.0, 5.0, 10.0]), np.array([0.0, 8.0, 12.0]))]

_REF = {}


def ref(i):
    """Reference result of case ``i`` (computed once per session, kept in memory only)."""
    if i not in _REF:
        n, _, D, S = CASES[i]
        _REF[i] = reference_solve(n, D, S)
    return _REF[i]


# ---------------------------------------------------------------------------------------------
# the reference on its own


def test_reference_constants_match_spec():
    assert A_VERT == pytest.approx(32.152, abs=5e-4)
    assert B_INI == pytest.approx(43.4027, abs=5e-5)
    assert 2 * 17.8979 * math.sin(math.radians(60)) == pytest.approx(31.000, abs=5e-4)


@pytest.mark.parametrize('n', [4, 5])
def test_reference_straight_arm(n):
    S = np.random.default_rng(n).uniform(0.4, 2.5, 3 * n)
    r = reference_solve(n, np.zeros(3), S)
    assert r['converged']
    assert r['energy'] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(r['tip_position'], [0.0, 0.0, 37.5 * n + 1.5], atol=1e-9)
    # the twists cancel pairwise: an odd number of modules leaves one counter-clockwise +phi
    tw = math.radians(10.0) * (n % 2)
    Rz = np.array([[math.cos(tw), -math.sin(tw), 0], [math.sin(tw), math.cos(tw), 0], [0, 0, 1]])
    np.testing.assert_allclose(r['tip_rotation'], Rz, atol=1e-12)
    np.testing.assert_allclose(r['chords'], B_INI, atol=1e-9)
    np.testing.assert_allclose(r['vertical_lengths'], A_VERT, atol=1e-9)
    np.testing.assert_allclose(r['tendon_tension'], 0.0, atol=0)
    np.testing.assert_allclose(r['tendon_displacement'], 0.0, atol=1e-9)
    # plate poses: base plate = world, plate j bottom face 37.5 j mm up; tip 1.5 mm above plate N
    assert r['plate_poses'].shape == (n + 1, 4, 4)
    np.testing.assert_allclose(r['plate_poses'][:, 2, 3], 37.5 * np.arange(n + 1), atol=1e-9)


def test_reference_fold_term_is_finite_and_smooth_at_the_straight_link():
    g, dg = fold_sq(np.array([B_INI]))
    assert g[0] == 0.0 and dg[0] == pytest.approx(-8.0 / B_INI, rel=1e-12)
    b = np.array([B_INI * (1 - 1e-9), 30.0, 10.0, B_MIN])
    g, dg = fold_sq(b)
    np.testing.assert_allclose(g, (2 * np.arccos(b / B_INI)) ** 2, rtol=1e-6)
    e = 1e-6
    np.testing.assert_allclose(dg, (fold_sq(b + e)[0] - fold_sq(b - e)[0]) / (2 * e), rtol=1e-6)


@pytest.mark.parametrize('spread', [1e-5, 0.05, 0.4])
def test_reference_derivatives_match_finite_differences(spread):
    n = 4
    rng = np.random.default_rng(7)
    m = ReferenceModel(n, rng.uniform(0.4, 2.5, 3 * n))
    x = np.zeros(m.nvar)
    x[:6 * n] = rng.normal(size=6 * n) * spread * np.tile([1, 1, 1, 10, 10, 10], n)
    ev = m.evaluate(x)
    e = 1e-6
    g_fd = np.zeros(6 * n)
    dL_fd = np.zeros((n, 6, 6 * n))
    for i in range(6 * n):
        xp, xm = x.copy(), x.copy()
        xp[i] += e
        xm[i] -= e
        ep, em = m.evaluate(xp), m.evaluate(xm)
        g_fd[i] = (ep['E'].sum() - em['E'].sum()) / (2 * e)
        dL_fd[:, :, i] = (ep['L'] - em['L']) / (2 * e)
    np.testing.assert_allclose(ev['gE'].ravel(), g_fd, atol=1e-6 * max(1.0, np.abs(g_fd).max()))
    dL = np.zeros_like(dL_fd)
    for j in range(n):
        dL[j, :, 6 * j:6 * j + 6] = ev['dL'][j]
    np.testing.assert_allclose(dL, dL_fd, atol=1e-6)


@pytest.mark.parametrize('i', [1, 4, 10, 16, 23])
def test_reference_invariants(i):
    n, _, D, S = CASES[i]
    r = ref(i)
    assert r['converged']
    np.testing.assert_allclose(r['vertical_lengths'], A_VERT, atol=1e-6)
    assert np.all(r['chords'] >= B_MIN - 1e-6) and np.all(r['chords'] <= B_INI + 1e-6)
    T, u = r['tendon_tension'], r['shortfall']
    assert np.all(T >= 0) and np.all(T <= F_LIMIT)
    stalled = u > 1e-4
    np.testing.assert_allclose(T[stalled], F_LIMIT, atol=1e-12)
    assert np.all(T[~stalled] < F_LIMIT - 1e-4)
    np.testing.assert_allclose(r['motor_displacement'], D - u, atol=0)
    assert np.all(r['motor_displacement'] <= D + 1e-12)
    # the face is at least as short as the motor pulled; exactly so while the tendon is taut
    assert np.all(r['tendon_displacement'] >= r['motor_displacement'] - 1e-6)
    taut = T > 0
    np.testing.assert_allclose(r['tendon_displacement'][taut], r['motor_displacement'][taut],
                               atol=1e-6)
    assert r['kkt_residual'] < 1e-5
    assert np.all(r['tension_spread'] < 1e-5)


def test_reference_is_symmetric_under_a_third_turn():
    """Relabelling faces k -> k+1 (tendons, stiffnesses) turns the arm by 120 deg about z."""
    i = 7
    n, _, D, S = CASES[i]
    perm = [2, 0, 1]                       # new face k+1 carries old face k
    r2 = reference_solve(n, D[perm], S.reshape(n, 3)[:, perm].ravel())
    c, s = math.cos(2 * math.pi / 3), math.sin(2 * math.pi / 3)
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    np.testing.assert_allclose(r2['tip_position'], Rz @ ref(i)['tip_position'], atol=1e-4)
    np.testing.assert_allclose(r2['tendon_tension'], ref(i)['tendon_tension'][perm], atol=1e-6)


def test_reference_tension_is_the_derivative_of_the_optimal_value():
    """T_k = dV/dd_k with V = E + F_l sum u (envelope theorem), by central differences."""
    i = 7                                  # tendon 1 taut below the limit, tendon 3 stalled
    n, _, D, S = CASES[i]
    r = ref(i)
    assert 0.01 < r['tendon_tension'][0] < F_LIMIT - 0.01 and r['shortfall'][2] > 1
    h = 0.05

    def V(res):
        return res['energy'] + F_LIMIT * res['shortfall'].sum()

    for k in (0, 2):
        e = np.zeros(3)
        e[k] = h
        vp = V(reference_solve(n, D + e, S, start=r))
        vm = V(reference_solve(n, D - e, S, start=r))
        assert (vp - vm) / (2 * h) == pytest.approx(r['tendon_tension'][k], abs=2e-5)


def test_reference_does_not_depend_on_the_increment():
    i = 1
    n, _, D, S = CASES[i]
    fine = reference_solve(n, D, S, steps_mm=0.5, predictor=False)
    np.testing.assert_allclose(fine['tip_position'], ref(i)['tip_position'], atol=1e-3)
    np.testing.assert_allclose(fine['tendon_tension'], ref(i)['tendon_tension'], atol=1e-5)


def test_case_set_covers_binding_and_free_force_limit():
    stalled = [bool(np.any(ref(i)['shortfall'] > 1e-3)) for i in range(len(CASES))]
    for n in (4, 5):
        sel = [s for s, (m, _, _, _) in zip(stalled, CASES) if m == n]
        assert sum(sel) >= 4 and len(sel) - sum(sel) >= 4, (n, sel)
    assert len(CASES) >= 20
    for i, c in enumerate(CASES):
        if c[1] == 'slack':
            r = ref(i)
            assert r['tendon_tension'][2] == 0 and r['tendon_displacement'][2] > 1.0, i


# ---------------------------------------------------------------------------------------------
# the fast model against the reference


@pytest.fixture(scope='module')
def models():
    return {n: ForwardModel(n_modules=n) for n in (4, 5)}


def _compare(eq, r, label):
    """Errors of a fast equilibrium ``eq`` (attributes) against a reference dict ``r``."""
    err = dict(
        tip=np.abs(np.asarray(eq['tip_position']) - r['tip_position']).max(),
        tip_rot=np.abs(np.asarray(eq['tip_rotation']) - r['tip_rotation']).max(),
        chords=np.abs(np.asarray(eq['chords']) - r['chords']).max(),
        plates=np.abs(np.asarray(eq['plate_poses'])[:, :3, 3] - r['plate_poses'][:, :3, 3]).max(),
        # the fast model's tendon_displacement is the motor's (d - u); its face_shortening is
        # N b_ini - sum b, which the reference calls tendon_displacement
        displacement=max(
            np.abs(np.asarray(eq['tendon_displacement']) - r['motor_displacement']).max(),
            np.abs(np.asarray(eq['face_shortening']) - r['tendon_displacement']).max()),
        tension=np.abs(np.asarray(eq['tendon_tension']) - r['tendon_tension']).max(),
        energy=abs(float(eq['energy']) - r['energy']),
    )
    msg = (f"{label}: errors {({k: float(f'{v:.3g}') for k, v in err.items()})}\n"
           f"  fast tip {np.asarray(eq['tip_position'])} ref tip {r['tip_position']}\n"
           f"  fast T {np.asarray(eq['tendon_tension'])} ref T {r['tendon_tension']}\n"
           f"  fast d {np.asarray(eq['tendon_displacement'])} ref d {r['tendon_displacement']}")
    assert err['tip'] <= TIP_TOL, msg
    assert err['chords'] <= LEN_TOL, msg
    assert err['plates'] <= LEN_TOL, msg
    assert err['displacement'] <= LEN_TOL, msg
    assert err['tension'] <= TENSION_TOL, msg
    assert err['tip_rot'] <= ROT_TOL, msg
    assert err['energy'] <= 1e-4 * max(1.0, abs(r['energy'])), msg
    return err


def _fields(eq, b=None):
    names = ['tip_position', 'tip_rotation', 'chords', 'plate_poses', 'tendon_displacement',
             'face_shortening', 'tendon_tension', 'energy', 'converged']
    return {k: (getattr(eq, k) if b is None else np.asarray(getattr(eq, k))[b]) for k in names}


@pytest.mark.parametrize('i', range(len(CASES)), ids=CASE_IDS)
def test_fast_model_matches_reference(models, i):
    n, kind, D, S = CASES[i]
    assert ref(i)['converged'], f'reference did not converge on {CASE_IDS[i]}'
    eq = models[n].solve(D, S)
    f = _fields(eq)
    assert bool(f['converged']), f'case {CASE_IDS[i]} D={D} not converged'
    _compare(f, ref(i), f'case {CASE_IDS[i]} D={D.tolist()}')


@pytest.mark.parametrize('n', [4, 5])
def test_fast_batch_matches_reference(models, n):
    idx = [i for i, c in enumerate(CASES) if c[0] == n]
    D = np.stack([CASES[i][2] for i in idx])
    S = np.stack([CASES[i][3] for i in idx])
    batch = models[n].solve_batch(D, S)
    for b, i in enumerate(idx):
        f = _fields(batch, b)
        assert bool(f['converged']), f'batch case {CASE_IDS[i]} not converged'
        _compare(f, ref(i), f'batch case {CASE_IDS[i]} D={CASES[i][2].tolist()}')


@pytest.mark.parametrize('w', range(len(WARM)))
def test_fast_warm_start_matches_reference(models, w):
    i, D1, D2 = WARM[w]
    n, _, _, S = CASES[i]
    r1 = reference_solve(n, D1, S)
    r2 = reference_solve(n, D2, S, start=r1)
    fm = models[n]
    eq1 = fm.solve(D1, S)
    _compare(_fields(eq1), r1, f'warm {w} first leg D1={D1.tolist()}')
    eq2 = fm.solve(D2, S, start=eq1)
    assert bool(eq2.converged)
    _compare(_fields(eq2), r2, f'warm {w} D1={D1.tolist()} -> D2={D2.tolist()}')
