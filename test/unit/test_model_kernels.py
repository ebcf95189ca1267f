"""The model's numba kernels one by one, against naive versions.

Each kernel is checked against something written independently of it: the spec's geometric
constraints for the FK, a plain numpy evaluation of the spec's joint angles for the energy,
central finite differences for every derivative (FK sensitivity, energy gradient, energy
Hessian, VSJ term), numpy's linear algebra for the solver's small dense solves, and the
parameter object for the packed layout. The whole solver is checked against the independent
scipy reference in ``test_model_reference.py``.
"""
from __future__ import annotations

import numpy as np
import pytest

from origami_ros.model import ForwardModel, layout
from origami_ros.model.dense import chol_solve_shift, small_solve
from origami_ros.model.energy import arm_hessian, gamma_sq_derivs, module_joint_terms
from origami_ros.model.kinematics import module_fk

H_FD = 1e-5     # mm, central-difference step of the derivative checks


@pytest.fixture(scope='module')
def fm():
    return ForwardModel(4)


@pytest.fixture(scope='module')
def configurations(fm):
    """(chords (3,), psi (3,), chirality row) of modules of solved arms: straight, bent, folded."""
    rng = np.random.default_rng(2024)
    D = np.array([[0.0, 0.0, 0.0], [25.0, 3.0, 0.0], [60.0, 0.0, 40.0], [10.0, 90.0, 20.0]])
    S = rng.uniform(0.4, 1.2, (len(D), 12))
    eq = fm.solve_batch(D, S)
    assert eq.converged.all()
    out = []
    for i in range(len(D)):
        for j in range(fm.n):
            out.append((eq.chords[i, j].copy(), eq.psi[i, j].copy(), int(fm.arm.chir[j])))
    # off-equilibrium chords too (the kernels must not rely on equilibrium)
    for b, psi, c in list(out[4:8]):
        out.append((np.clip(b - rng.uniform(0, 2, 3), 4.0, None), psi, c))
    return out


def spec_module(fm, c):
    """Bottom points, rest top points and the 6 links (lower, upper index) of a module (spec)."""
    p = fm.params
    th = 2 * np.pi * np.arange(3) / 3
    P = np.stack([p.r * np.cos(th), p.r * np.sin(th), np.zeros(3)], 1)
    chir = +1 if c == layout.CCW else -1
    a = chir * p.phi
    R0 = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    Qrest = P @ R0.T + [0, 0, p.h]
    vertical = [(k, k) for k in range(3)]
    if chir > 0:
        diagonal = [((k + 1) % 3, k) for k in range(3)]      # face k: P_{k+1} -- Q_k
    else:
        diagonal = [(k, (k + 1) % 3) for k in range(3)]      # face k: P_k -- Q_{k+1}
    return P, Qrest, R0, vertical + diagonal


def naive_joint_energy(fm, c, Q, R):
    """1/2 kappa sum of squared joint angles, straight from the spec, given the FK's Q and R."""
    P, Qrest, R0, links = spec_module(fm, c)
    acc = 0.0
    for lo, up in links:
        u = Q[up] - P[lo]
        u0 = Qrest[up] - P[lo]
        for cur, rest in ((u, u0), (R.T @ u, R0.T @ u0)):      # bottom frame, top frame
            cos = cur @ rest / np.linalg.norm(cur) / np.linalg.norm(rest)
            sin = np.linalg.norm(np.cross(cur, rest)) / np.linalg.norm(cur) / np.linalg.norm(rest)
            acc += np.arctan2(sin, cos) ** 2
    return 0.5 * fm.params.kappa * acc


# ---------------------------------------------------------------------------------------------
# layout and packing
# ---------------------------------------------------------------------------------------------


def test_packed_parameters_match_the_parameter_object(fm):
    p = fm.params
    prm = fm.arm.prm
    expect = {'P_R': p.r, 'P_H': p.h, 'P_PHI': p.phi, 'P_A': p.a, 'P_BINI': p.b_ini,
              'P_BMIN': p.b_min, 'P_KAPPA': p.kappa, 'P_FL': p.force_limit, 'P_L': p.l,
              'P_SUB': p.solver.substep_mm, 'P_MAXIT': p.solver.max_iter,
              'P_TOLK': p.solver.tol_kkt, 'P_TOLF': p.solver.tol_feas,
              'P_BASE': p.plate_thickness + p.protrusion,
              'P_STACK': 2 * p.protrusion + p.plate_thickness,
              'P_TIP': p.plate_thickness + p.protrusion, 'P_PLATE': p.protrusion}
    names = sorted(n for n in dir(layout) if n.startswith('P_'))
    assert names == sorted(expect)
    assert sorted(getattr(layout, n) for n in names) == list(range(layout.N_PARAMS))
    for name, value in expect.items():
        assert prm[getattr(layout, name)] == pytest.approx(value, rel=1e-15), name


def _blocks(prefix, sizes, end, start=0):
    """Offsets named ``prefix*`` with their sizes tile [start, end) without gaps or overlaps."""
    offs = sorted((getattr(layout, prefix + n), sizes[n], n) for n in sizes)
    pos = start
    for off, size, name in offs:
        assert off == pos, (name, off, pos)
        pos += size
    assert pos == end


def test_offsets_tile_their_arrays():
    _blocks('T_', {'P': 9, 'E': 9, 'W': 9, 'PSI_REST': 3, 'PARTNER': 3, 'CHORD': 3, 'LOW': 6,
                   'UP': 6, 'U0': 18, 'U0TOP': 18}, layout.TAB_LEN)
    _blocks('W_', {'Q': 3, 'DQ': 3, 'R': 3, 'C': 3, 'F': 3, 'O': 1, 'JINV': 3, 'DPSI': 3,
                   'PHI': 1, 'PSC': 1}, layout.W_ROWS)
    _blocks('X_', {'V': 3, 'QD': 9, 'DQD': 9, 'CD': 9, 'GD': 9, 'WD': 3, 'OD': 3, 'TD': 3,
                   'SC': 3, 'TAU': 1, 'TP': 1}, layout.X_ROWS, start=layout.W_ROWS)
    _blocks('L_', {'E': 1, 'G': 3, 'DP': 9, 'TH': 12}, layout.L_LEN)
    _blocks('K_', {'OK': 1, 'CHIR': 1, 'B': 3, 'PSI': 3, 'PRM': len(layout.KEY_PRM)}, layout.K_LEN,
            start=layout.L_LEN)


@pytest.mark.parametrize('c', [layout.CCW, layout.CW])
def test_chirality_table_holds_the_spec_geometry(fm, c):
    P, Qrest, R0, links = spec_module(fm, c)
    tab = fm.arm.tabs[c]
    np.testing.assert_allclose(tab[layout.T_P:layout.T_P + 9].reshape(3, 3), P, atol=1e-12)
    low = tab[layout.T_LOW:layout.T_LOW + 6].astype(int)
    up = tab[layout.T_UP:layout.T_UP + 6].astype(int)
    assert list(zip(low, up)) == links
    u0 = np.array([Qrest[u] - P[lo] for lo, u in links])
    u0 /= np.linalg.norm(u0, axis=1, keepdims=True)
    np.testing.assert_allclose(tab[layout.T_U0:layout.T_U0 + 18].reshape(6, 3), u0, atol=1e-12)
    np.testing.assert_allclose(tab[layout.T_U0TOP:layout.T_U0TOP + 18].reshape(6, 3),
                               u0 @ R0, atol=1e-12)
    # at the rest angles the FK points are the rest shape
    ok, psi, Q, R, o = module_fk(np.full(3, fm.params.b_ini),
                                 tab[layout.T_PSI_REST:layout.T_PSI_REST + 3].copy(),
                                 fm.arm.tabs, c, fm.arm.prm)
    assert ok
    np.testing.assert_allclose(Q, Qrest, atol=1e-9)
    np.testing.assert_allclose(R, R0, atol=1e-9)
    np.testing.assert_allclose(o, [0, 0, fm.params.h], atol=1e-9)


# ---------------------------------------------------------------------------------------------
# kinematics
# ---------------------------------------------------------------------------------------------


def test_fk_satisfies_the_link_constraints(fm, configurations):
    p = fm.params
    for b, psi0, c in configurations:
        P, _, _, links = spec_module(fm, c)
        ok, psi, Q, R, o = module_fk(b, psi0 + 0.01, fm.arm.tabs, c, fm.arm.prm)
        assert ok
        for k, (lo, up) in enumerate(links):
            want = p.a if k < 3 else b[k - 3]
            assert np.linalg.norm(Q[up] - P[lo]) == pytest.approx(want, abs=1e-9)
        for k in range(3):
            assert np.linalg.norm(Q[k] - Q[(k + 1) % 3]) == pytest.approx(p.l, abs=1e-9)
        # the top joint frame: origin at the centroid, x towards Q_1, z the triangle's normal
        np.testing.assert_allclose(o, Q.mean(0), atol=1e-12)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        x = (Q[0] - o) / np.linalg.norm(Q[0] - o)
        n = np.cross(Q[1] - Q[0], Q[2] - Q[0])
        np.testing.assert_allclose(R[:, 0], x, atol=1e-12)
        np.testing.assert_allclose(R[:, 2], n / np.linalg.norm(n), atol=1e-12)


def test_fk_refuses_a_branch_jump(fm):
    """Started far from the rest angles the FK may converge to another assembly mode: refused."""
    tabs, prm = fm.arm.tabs, fm.arm.prm
    rest = tabs[layout.CCW, layout.T_PSI_REST:layout.T_PSI_REST + 3].copy()
    ok, psi, *_ = module_fk(np.full(3, fm.params.b_ini), rest + 1.5, tabs, layout.CCW, prm)
    if ok:               # converged within FK_MAX_JUMP of its (far) start: not the rest mode
        assert np.abs(psi - rest).max() > 0.1
    else:
        np.testing.assert_array_equal(psi, rest + 1.5)     # restored on failure


def test_fk_sensitivity_matches_finite_differences(fm, configurations):
    tabs, prm = fm.arm.tabs, fm.arm.prm
    for b, psi, c in configurations:
        ok, psi, _, _, _, dpsi = module_joint_terms(b, psi, tabs, c, prm)
        assert ok
        fd = np.zeros((3, 3))
        for q in range(3):
            e = np.zeros(3)
            e[q] = H_FD
            okp, pp, *_ = module_fk(b + e, psi, tabs, c, prm)
            okm, pm, *_ = module_fk(b - e, psi, tabs, c, prm)
            assert okp and okm
            fd[:, q] = (pp - pm) / (2 * H_FD)
        np.testing.assert_allclose(dpsi, fd, rtol=0, atol=1e-7 * max(1.0, np.abs(fd).max()))


# ---------------------------------------------------------------------------------------------
# energy and its derivatives
# ---------------------------------------------------------------------------------------------


def test_joint_energy_matches_the_spec_angles(fm, configurations):
    tabs, prm = fm.arm.tabs, fm.arm.prm
    energies = []
    for b, psi, c in configurations:
        ok, psi, e, *_ = module_joint_terms(b, psi, tabs, c, prm)
        ok2, _, Q, R, _ = module_fk(b, psi, tabs, c, prm)
        assert ok and ok2
        assert e == pytest.approx(naive_joint_energy(fm, c, Q, R), rel=1e-9, abs=1e-14)
        energies.append(e)
    assert energies[0] == pytest.approx(0.0, abs=1e-20)      # straight module: no bending
    assert max(energies) > 1e-3                               # and some that bend a lot


def _joint_terms(fm, b, psi, c):
    ok, _, e, g, H, _ = module_joint_terms(b, psi, fm.arm.tabs, c, fm.arm.prm)
    assert ok
    return e, g, H


def test_joint_gradient_matches_finite_differences(fm, configurations):
    for b, psi, c in configurations:
        _, g, _ = _joint_terms(fm, b, psi, c)
        fd = np.zeros(3)
        for q in range(3):
            e = np.zeros(3)
            e[q] = H_FD
            fd[q] = (_joint_terms(fm, b + e, psi, c)[0]
                     - _joint_terms(fm, b - e, psi, c)[0]) / (2 * H_FD)
        np.testing.assert_allclose(g, fd, rtol=0, atol=1e-7 * max(1e-3, np.abs(fd).max()))


def test_joint_hessian_matches_finite_differences_of_the_gradient(fm, configurations):
    for b, psi, c in configurations:
        _, _, H = _joint_terms(fm, b, psi, c)
        fd = np.zeros((3, 3))
        for q in range(3):
            e = np.zeros(3)
            e[q] = H_FD
            fd[:, q] = (_joint_terms(fm, b + e, psi, c)[1]
                        - _joint_terms(fm, b - e, psi, c)[1]) / (2 * H_FD)
        np.testing.assert_allclose(H, H.T, atol=1e-15)
        np.testing.assert_allclose(H, fd, rtol=0, atol=1e-6 * max(1e-3, np.abs(fd).max()))


def test_vsj_term_matches_numpy_and_is_finite_at_the_straight_link(fm):
    b_ini = fm.params.b_ini
    for b in np.concatenate([np.linspace(4.0, b_ini - 0.01, 25), [b_ini - 1e-3]]):
        g2, d1, d2 = gamma_sq_derivs(b, b_ini)
        assert g2 == pytest.approx((2 * np.arccos(b / b_ini)) ** 2, rel=1e-12)
        f = [(2 * np.arccos((b + t) / b_ini)) ** 2 for t in (-1e-4, 1e-4)]
        assert d1 == pytest.approx((f[1] - f[0]) / 2e-4, rel=1e-6)
        d1p, d1m = gamma_sq_derivs(b + H_FD, b_ini)[1], gamma_sq_derivs(b - H_FD, b_ini)[1]
        assert d2 == pytest.approx((d1p - d1m) / (2 * H_FD), rel=1e-6)
    # straight link: gamma^2 ~ 8 (1 - b / b_ini), so the slope is -8 / b_ini, all finite
    g2, d1, d2 = gamma_sq_derivs(b_ini, b_ini)
    assert g2 == 0.0 and d1 == pytest.approx(-8 / b_ini) and np.isfinite(d2)
    # continuous across the switch to the series (1 - b / b_ini = 1e-6)
    b_switch = b_ini * (1 - 1e-6)
    lo = gamma_sq_derivs(np.nextafter(b_switch, 0.0), b_ini)
    hi = gamma_sq_derivs(np.nextafter(b_switch, np.inf), b_ini)
    np.testing.assert_allclose(lo[:2], hi[:2], rtol=1e-8)
    # the closed-form d2 loses about six digits to cancellation just above the switch
    assert lo[2] == pytest.approx(hi[2], rel=1e-5)


def test_arm_hessian_matches_second_differences_of_the_energy(fm):
    """The whole arm's Hessian (goal-side sensitivity uses it) against fm.energy alone."""
    rng = np.random.default_rng(8)
    S = rng.uniform(0.4, 1.2, 12)
    eq = fm.solve(np.array([30.0, 8.0, 0.0]), S)
    b = eq.chords.copy()
    s = S.reshape(4, 3)
    H = np.zeros((4, 3, 3))
    assert arm_hessian(b, eq.psi.copy(), s, fm.arm, H)
    h = 1e-4
    inside = b < fm.params.b_ini - 10 * h        # the VSJ term has a kink at the straight link
    assert inside.sum() >= 4
    for j in range(4):
        for k in np.flatnonzero(inside[j]):
            for q in np.flatnonzero(inside[j]):
                def E(dk, dq, j=j, k=k, q=q):
                    x = b.copy()
                    x[j, k] += dk
                    x[j, q] += dq
                    return fm.energy(x, S, eq.psi)
                fd = (E(h, h) - E(h, -h) - E(-h, h) + E(-h, -h)) / (4 * h * h)
                assert H[j, k, q] == pytest.approx(fd, rel=1e-4, abs=1e-7), (j, k, q)


# ---------------------------------------------------------------------------------------------
# the solver's small dense solves
# ---------------------------------------------------------------------------------------------


def test_modified_cholesky_solves_and_shifts_only_indefinite_blocks():
    rng = np.random.default_rng(1)
    L, y = np.zeros((3, 3)), np.zeros(3)
    for _ in range(20):
        A = rng.normal(size=(3, 3))
        spd = A @ A.T + 0.1 * np.eye(3)
        rhs = rng.normal(size=(3, 4))
        out = np.zeros((3, 4))
        delta = chol_solve_shift(spd, rhs, 4, out, L, y)
        assert delta == 0.0
        np.testing.assert_allclose(out, np.linalg.solve(spd, rhs), rtol=1e-10, atol=1e-12)
        indef = spd - (np.linalg.eigvalsh(spd)[0] + 0.5) * np.eye(3)     # one eigenvalue < 0
        delta = chol_solve_shift(indef, rhs, 4, out, L, y)
        assert delta > 0 and np.linalg.eigvalsh(indef + delta * np.eye(3))[0] > 0
        np.testing.assert_allclose(out, np.linalg.solve(indef + delta * np.eye(3), rhs),
                                   rtol=1e-8, atol=1e-10)


def test_small_solve_matches_numpy_on_selected_rows():
    rng = np.random.default_rng(2)
    A = np.zeros((3, 4))
    for n in (1, 2, 3):
        for _ in range(10):
            M = rng.normal(size=(3, 3))
            rhs = rng.normal(size=3)
            idx = np.sort(rng.choice(3, n, replace=False)).astype(np.int64)
            out = np.full(3, 7.0)
            assert small_solve(M, rhs, idx, n, out, A)
            np.testing.assert_allclose(out[idx], np.linalg.solve(M[np.ix_(idx, idx)], rhs[idx]),
                                       rtol=1e-10)
            assert np.all(np.delete(out, idx) == 7.0)                    # others untouched
    assert not small_solve(np.zeros((3, 3)), np.ones(3), np.arange(3), 3, np.zeros(3), A)
