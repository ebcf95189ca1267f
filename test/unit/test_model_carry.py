"""What an Equilibrium carries for the next solve (joint terms, frames) changes no result.

A warm solve takes its start point's FK, energy and gradient from the start equilibrium while
its chords, FK angles and parameters still match the key they were computed for; otherwise it
evaluates them. Likewise its first Hessian takes the carried circle points and top frame
(``joint_frames``) at their key. The expectation here is the solve that computes them itself (the
same start with what it carries removed): the results must be the same numbers, bit for bit.
"""
from dataclasses import replace

import numpy as np
import pytest

from origami_ros.model import ForwardModel
from origami_ros.model.layout import F_B, F_LEN, F_O, F_OK, F_PSI, F_QR, K_LEN, K_OK, L_G


@pytest.fixture(scope='module')
def fm():
    return ForwardModel(5)


@pytest.fixture(scope='module')
def start(fm):
    rng = np.random.default_rng(3)
    S = rng.uniform(0.4, 2.5, (6, 15))
    eq = fm.solve_batch(rng.uniform(0, 60, (6, 3)), S)
    assert eq.converged.all()
    return eq, S, np.clip(eq.command + rng.uniform(-5, 5, (6, 3)), 0, 170)


def without_terms(eq):
    return replace(eq, joint_terms=np.zeros_like(eq.joint_terms))


def assert_same(a, b):
    for name in ('chords', 'psi', 'tendon_tension', 'tip_position', 'energy', 'iterations'):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_carried_terms_give_the_same_equilibria(fm, start):
    eq, S, D = start
    assert (eq.joint_terms.shape == (6, 5, K_LEN)) and (eq.joint_terms[..., K_OK] == 1.0).all()
    e1, e0 = fm.solve_batch(D, S, start=eq), fm.solve_batch(D, S, start=without_terms(eq))
    assert e1.converged.all()
    assert_same(e1, e0)
    # a walk of warm steps, each from the last, agrees all along
    a, b = e1, e0
    for k in range(3):
        D = np.clip(D + 3.0 * (-1) ** k, 0, 170)
        a, b = fm.solve_batch(D, S, start=a), fm.solve_batch(D, S, start=without_terms(b))
        assert_same(a, b)


def test_matching_terms_are_used(fm, start):
    """A matching key is trusted: poisoned gradients in it change the first Newton step."""
    eq, S, D = start
    bad = eq.joint_terms.copy()
    bad[..., L_G:L_G + 3] += 1.0
    e_bad = fm.solve_batch(D, S, start=replace(eq, joint_terms=bad))
    e_ok = fm.solve_batch(D, S, start=eq)
    assert not np.array_equal(e_bad.chords, e_ok.chords)


def test_edited_chords_or_other_parameters_are_evaluated_again(fm, start):
    eq, S, D = start
    # chords edited after the solve (as the command guard's corrector does): stale terms
    moved = replace(eq, chords=np.minimum(eq.chords + 0.01, fm.params.b_ini))
    assert_same(fm.solve_batch(D, S, start=moved),
                fm.solve_batch(D, S, start=without_terms(moved)))
    # another joint stiffness: per arm (domain randomisation) and as another model
    kap = np.full(6, 1.3 * fm.params.kappa)
    assert_same(fm.solve_batch(D, S, start=eq, kappa=kap),
                fm.solve_batch(D, S, start=without_terms(eq), kappa=kap))
    other = ForwardModel(5, kappa=1.3 * fm.params.kappa)
    assert_same(other.solve_batch(D, S, start=eq),
                other.solve_batch(D, S, start=without_terms(eq)))
    # terms of the wrong width are ignored, not read out of bounds
    short = replace(eq, joint_terms=eq.joint_terms[..., :K_LEN - 1])
    assert_same(fm.solve_batch(D, S, start=short), fm.solve_batch(D, S, start=without_terms(eq)))


# --- the circle points and top frame (``joint_frames``), carried for the first Hessian --------

def without_frames(eq):
    return replace(eq, joint_frames=np.zeros_like(eq.joint_frames))


def test_carried_frames_give_the_same_equilibria(fm, start):
    """The carried frame rows are the numbers the first Hessian would compute: same results."""
    eq, S, D = start
    assert eq.joint_frames.shape == (6, 5, F_LEN) and (eq.joint_frames[..., F_OK] == 1.0).all()
    # the frame's key is the chords and angles the equilibrium reports
    np.testing.assert_array_equal(eq.joint_frames[..., F_B:F_B + 3], eq.chords)
    np.testing.assert_array_equal(eq.joint_frames[..., F_PSI:F_PSI + 3], eq.psi)
    a, b = fm.solve_batch(D, S, start=eq), fm.solve_batch(D, S, start=without_frames(eq))
    assert a.converged.all()
    assert_same(a, b)
    for k in range(3):
        D = np.clip(D - 4.0 * (-1) ** k, 0, 170)
        a, b = fm.solve_batch(D, S, start=a), fm.solve_batch(D, S, start=without_frames(b))
        assert_same(a, b)


def test_frames_are_used_only_at_their_key(fm, start):
    """Poisoned frame rows change the solve under a matching key, and nothing under another."""
    eq, S, D = start
    bad = eq.joint_frames.copy()
    bad[..., F_QR:F_O + 3] *= 1.01
    e_bad = fm.solve_batch(D, S, start=replace(eq, joint_frames=bad))
    e_ok = fm.solve_batch(D, S, start=without_frames(eq))
    assert not np.array_equal(e_bad.chords, e_ok.chords)
    # the same poisoned rows keyed at other angles (or of the wrong width) are not taken
    bad[..., F_PSI] += 1e-9
    assert_same(fm.solve_batch(D, S, start=replace(eq, joint_frames=bad)), e_ok)
    assert_same(fm.solve_batch(D, S, start=replace(eq, joint_frames=bad[..., :F_LEN - 1])), e_ok)
    # edited chords (the corrector) leave the carried terms' key, so the frames are not taken
    moved = replace(eq, chords=np.minimum(eq.chords + 0.01, fm.params.b_ini),
                    joint_frames=eq.joint_frames * 1.01)
    assert_same(fm.solve_batch(D, S, start=moved),
                fm.solve_batch(D, S, start=without_frames(without_terms(moved))))
