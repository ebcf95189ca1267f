"""Physics invariants of the fast forward model (independent expectations, no stored outputs)."""
import numpy as np
import pytest

from origami_ros.model import ForwardModel


@pytest.fixture(scope='module')
def fm5():
    return ForwardModel(5)


@pytest.fixture(scope='module')
def fm4():
    return ForwardModel(4)


def joint_points(fm, eq):
    """World coordinates of P_k (bottom) and Q_k (top) of every module, from the plate poses."""
    p = fm.params
    th = 2 * np.pi * np.arange(3) / 3
    loc = np.stack([p.r * np.cos(th), p.r * np.sin(th), np.zeros(3), np.ones(3)])  # (4, 3)
    P, Q = [], []
    for j in range(fm.n):
        below = eq.plate_poses[j].copy()
        lift = np.eye(4)
        lift[2, 3] = p.plate_thickness + p.protrusion   # plate j-1 pose -> module j bottom frame
        bottom = below @ lift
        down = np.eye(4)
        down[2, 3] = -p.protrusion                      # plate j pose -> module j top frame
        top = eq.plate_poses[j + 1] @ down
        P.append((bottom @ loc)[:3].T)
        Q.append((top @ loc)[:3].T)
    return np.array(P), np.array(Q)


@pytest.mark.parametrize('n', [1, 2, 4, 5])
def test_straight_arm(n):
    fm = ForwardModel(n)
    eq = fm.solve(np.zeros(3), np.full(3 * n, 1.0))
    assert eq.converged
    assert abs(eq.energy) < 1e-12
    np.testing.assert_allclose(eq.tip_position, [0, 0, 37.5 * n + 1.5], atol=1e-9)
    # pre-twists cancel pairwise: an odd number of modules leaves +phi about z
    ang = fm.params.phi if n % 2 else 0.0
    c, s = np.cos(ang), np.sin(ang)
    np.testing.assert_allclose(eq.tip_rotation, [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(eq.chords, fm.params.b_ini, atol=1e-12)
    np.testing.assert_allclose(eq.tendon_tension, 0.0, atol=1e-12)


def test_derived_geometry(fm5):
    p = fm5.params
    assert p.l == pytest.approx(31.000, abs=1e-3)
    assert p.a == pytest.approx(32.152, abs=1e-3)
    assert p.b_ini == pytest.approx(43.4027, abs=1e-4)


def random_cases(rng, n, k):
    S = rng.uniform(0.4, 2.5, (k, 3 * n))
    D = rng.uniform(0, 170, (k, 3)) * rng.uniform(0, 1, (k, 1))
    return D, S


def test_invariants_random(fm5):
    rng = np.random.default_rng(7)
    D, S = random_cases(rng, 5, 48)
    eq = fm5.solve_batch(D, S)
    p = fm5.params
    assert eq.converged.all()
    for name in ('chords', 'tip_position', 'tendon_tension', 'plate_poses', 'energy',
                 'vsj_angles'):
        assert np.all(np.isfinite(getattr(eq, name)))
    assert eq.chords.min() >= p.b_min - 1e-9 and eq.chords.max() <= p.b_ini + 1e-9
    assert eq.tendon_tension.min() >= -1e-12 and eq.tendon_tension.max() <= p.force_limit + 1e-12
    # achieved displacement never exceeds the command; falls short exactly when the motor stalls
    short = eq.tendon_displacement < D - 1e-6
    assert np.all(eq.tendon_displacement <= D + 1e-6)
    stalled = eq.tendon_tension >= p.force_limit - 1e-9
    assert np.array_equal(short, stalled & (D - eq.tendon_displacement > 1e-6))
    assert np.all(stalled[short])
    # taut (not stalled) tendons reach their command exactly
    assert np.all(np.abs(eq.tendon_displacement - D)[~stalled & (eq.tendon_tension > 1e-9)] < 1e-6)
    # rigid links: vertical links keep length a, diagonals have the reported chords
    for i in range(0, 48, 6):
        P, Q = joint_points(fm5, eq[i])
        for j in range(5):
            ccw = j % 2 == 0
            for k in range(3):
                assert np.linalg.norm(Q[j, k] - P[j, k]) == pytest.approx(p.a, abs=1e-7)
                lo, up = (P[j, (k + 1) % 3], Q[j, k]) if ccw else (P[j, k], Q[j, (k + 1) % 3])
                assert np.linalg.norm(up - lo) == pytest.approx(eq.chords[i][j, k], abs=1e-7)
            # the top joint points form the rigid plate triangle
            for k in range(3):
                assert np.linalg.norm(Q[j, k] - Q[j, (k + 1) % 3]) == pytest.approx(p.l, abs=1e-7)


def test_soft_joints_fold_first(fm5):
    """Pull tendon 1 on a design whose face 1 is soft only in modules 2 and 4."""
    S = np.full((5, 3), 2.5)
    S[1, 0] = S[3, 0] = 0.5
    eq = fm5.solve(np.array([20.0, 0, 0]), S.ravel())
    assert eq.converged
    b_ini = fm5.params.b_ini
    folded = b_ini - eq.chords[:, 0]
    assert folded[1] > 5 and folded[3] > 5
    # s = 2.5 > 1.6: rigid under F_l
    np.testing.assert_allclose(folded[[0, 2, 4]], 0.0, atol=1e-9)
    assert eq.tendon_displacement[0] == pytest.approx(20.0, abs=1e-6)
    assert 0 < eq.tendon_tension[0] < fm5.params.force_limit
    # the two soft modules of opposite chirality fold by similar amounts (same stiffness)
    assert folded[1] == pytest.approx(folded[3], rel=0.05)


def test_stiff_face_stalls(fm5):
    """A face of s = 2.5 everywhere cannot fold: the motor stalls at F_l with nothing achieved."""
    eq = fm5.solve(np.array([10.0, 0, 0]), np.full(15, 2.5))
    assert eq.converged
    assert eq.tendon_tension[0] == pytest.approx(fm5.params.force_limit)
    assert eq.tendon_displacement[0] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(eq.tip_position, [0, 0, 189.0], atol=1e-9)


def test_fold_threshold(fm5):
    """A straight VSJ starts folding once the tension passes ~4 s / b_ini (spec)."""
    b_ini = fm5.params.b_ini
    s = 1.2
    eq = fm5.solve(np.array([0.01, 0, 0]), np.full(15, s))
    assert eq.converged
    assert eq.tendon_tension[0] == pytest.approx(4 * s / b_ini, rel=0.02)


def test_first_order_optimality(fm5):
    """KKT conditions checked from outside with a central-difference gradient of the energy."""
    rng = np.random.default_rng(3)
    D, S = random_cases(rng, 5, 6)
    p = fm5.params
    h = 1e-4
    for i in range(6):
        eq = fm5.solve(D[i], S[i])
        assert eq.converged
        T = eq.tendon_tension
        for j in range(5):
            for k in range(3):
                bj = eq.chords[j, k]
                b = eq.chords.copy()
                if bj >= p.b_ini - 1e-9:
                    # at the straight link only the inside of the box exists: one-sided
                    # difference (second order); the bound's multiplier must be >= 0:
                    # dE/db + T <= 0
                    e0 = fm5.energy(b, S[i], eq.psi)
                    b[j, k] -= h
                    e1 = fm5.energy(b, S[i], eq.psi)
                    b[j, k] -= h
                    e2 = fm5.energy(b, S[i], eq.psi)
                    g = (3 * e0 - 4 * e1 + e2) / (2 * h) + T[k]
                    assert g <= 1e-6, (i, j, k, g)
                    continue
                b[j, k] += h
                ep = fm5.energy(b, S[i], eq.psi)
                b[j, k] -= 2 * h
                em = fm5.energy(b, S[i], eq.psi)
                g = (ep - em) / (2 * h) + T[k]           # dE/db + T (Lagrangian gradient)
                if bj <= p.b_min + 1e-9:
                    assert g >= -1e-6
                else:
                    assert abs(g) < 1e-6, (i, j, k, g)
        r = p.b_ini * 5 - eq.chords.sum(0) - D[i]            # achieved - commanded  (<= 0)
        assert np.all(r <= 1e-6)
        assert np.all((T < 1e-9) | (np.abs(r) < 1e-6) | (T > p.force_limit - 1e-9))


def test_continuation_increments_agree(fm5):
    rng = np.random.default_rng(11)
    D, S = random_cases(rng, 5, 4)
    for i in range(4):
        ends = []
        for n in (3, 30):
            eq = None
            for t in np.linspace(0, 1, n + 1)[1:]:
                eq = fm5.solve(t * D[i], S[i], start=eq)
                assert eq.converged
            ends.append(eq)
        np.testing.assert_allclose(ends[0].tip_position, ends[1].tip_position, atol=1e-6)
        np.testing.assert_allclose(ends[0].chords, ends[1].chords, atol=1e-6)


def test_solve_equals_solve_batch(fm4):
    rng = np.random.default_rng(5)
    D, S = random_cases(rng, 4, 5)
    batch = fm4.solve_batch(D, S)
    for i in range(5):
        eq = fm4.solve(D[i], S[i])
        np.testing.assert_array_equal(eq.tip_position, batch.tip_position[i])
        np.testing.assert_array_equal(eq.tendon_tension, batch.tendon_tension[i])
    # warm start from a batch equals warm start from each single
    D2 = np.clip(D + 4.0, 0, 170)
    b2 = fm4.solve_batch(D2, S, start=batch)
    for i in range(5):
        e2 = fm4.solve(D2[i], S[i], start=batch[i])
        np.testing.assert_allclose(e2.tip_position, b2.tip_position[i], atol=1e-12)


def test_twist_symmetry(fm4):
    """Two modules of opposite chirality cancel their pre-twists on the straight arm.

    Mirroring y -> -y swaps CCW and CW modules, so the top plate of module 2 is unrotated.
    """
    eq = fm4.solve(np.zeros(3), np.ones(12))
    np.testing.assert_allclose(eq.plate_poses[2][:3, :3], np.eye(3), atol=1e-12)
    # module 1 alone is rotated by +phi about z
    c, s = np.cos(fm4.params.phi), np.sin(fm4.params.phi)
    np.testing.assert_allclose(eq.plate_poses[1][:3, :3], [[c, -s, 0], [s, c, 0], [0, 0, 1]],
                               atol=1e-12)


@pytest.mark.parametrize('D,S,word', [
    (np.zeros(2), np.ones(15), 'D must have shape'),
    (np.zeros(3), np.ones(14), 'S must have shape'),
    (np.array([np.nan, 0, 0]), np.ones(15), 'D contains NaN'),
    (np.zeros(3), np.full(15, np.inf), 'S contains NaN'),
    (np.array([-1.0, 0, 0]), np.ones(15), r'D must lie in \[0, 170\]'),
    (np.array([171.0, 0, 0]), np.ones(15), r'D must lie in \[0, 170\]'),
    (np.zeros(3), np.full(15, 0.3), r'S must lie in \[0.4, 2.5\]'),
    (np.zeros(3), np.full(15, 2.6), r'S must lie in \[0.4, 2.5\]'),
])
def test_bad_input(fm5, D, S, word):
    with pytest.raises(ValueError, match=word):
        fm5.solve(D, S)


def test_never_nan_extremes(fm5):
    rng = np.random.default_rng(0)
    corners = np.array(np.meshgrid([0, 170], [0, 170], [0, 170])).reshape(3, -1).T.astype(float)
    S = np.concatenate([np.full((1, 15), 0.4), np.full((1, 15), 2.5),
                        rng.uniform(0.4, 2.5, (6, 15))])
    D = np.repeat(corners, len(S), axis=0)
    SS = np.tile(S, (len(corners), 1))
    eq = fm5.solve_batch(D, SS)
    for f in ('chords', 'tip_position', 'tip_rotation', 'tendon_tension', 'energy', 'plate_poses'):
        assert np.all(np.isfinite(getattr(eq, f)))
    assert eq.converged.mean() > 0.95


def test_released_tendon_reports_zero_tension(fm5):
    """A released tendon reports zero tension, also after a full stall.

    Back at D = 0 with every chord of the face straight, the tension is not unique; the spec
    asks for the smallest consistent value: 0.
    """
    S = np.array([0.6, 2.5, 1.2] * 5)
    e0 = fm5.solve(np.zeros(3), S)
    e1 = fm5.solve(np.array([20.0, 0, 0]), S, start=e0)
    assert e1.tendon_tension[0] > 0.05
    back = fm5.solve(np.zeros(3), S, start=e1)
    assert back.converged
    np.testing.assert_allclose(back.chords, fm5.params.b_ini, atol=1e-9)
    np.testing.assert_allclose(back.tendon_tension, 0.0, atol=1e-12)
    stalled = fm5.solve(np.array([0.0, 30.0, 0]), S, start=e0)       # face 2 is rigid: full stall
    assert stalled.tendon_tension[1] == pytest.approx(fm5.params.force_limit)
    released = fm5.solve(np.zeros(3), S, start=stalled)
    np.testing.assert_allclose(released.tendon_tension, 0.0, atol=1e-12)


def test_per_arm_force_limit_and_kappa_match_separate_models(fm4):
    """solve_batch with per-arm physics (domain randomisation) = one model per arm."""
    rng = np.random.default_rng(9)
    D = rng.uniform(0, 80, (3, 3))
    S = rng.uniform(0.4, 1.5, (3, 12))
    fl = np.array([0.1, 0.15, 0.2])
    kap = np.array([0.3, 0.5, 0.8])
    batch = fm4.solve_batch(D, S, force_limit=fl, kappa=kap)
    assert batch.converged.all()
    tips = []
    for i in range(3):
        ref = ForwardModel(4, force_limit=fl[i], kappa=kap[i]).solve(D[i], S[i])
        np.testing.assert_allclose(batch.tip_position[i], ref.tip_position, atol=1e-9)
        np.testing.assert_allclose(batch.tendon_tension[i], ref.tendon_tension, atol=1e-12)
        tips.append(ref.tip_position)
    assert np.ptp(np.array(tips), axis=0).max() > 1.0        # the parameters do matter
    with pytest.raises(ValueError, match='finite and positive'):
        fm4.solve_batch(D, S, kappa=[0.5, -1.0, 0.5])
