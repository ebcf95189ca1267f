"""The joint energy's inlined ``angle`` against libm's ``atan2`` (issue 25).

``joint_geometry.angle(sn, cs)`` replaces ``math.atan2`` for the link-end angles, ``sn >= 0``
(a norm) and any ``cs``: it must stay within 2 ulp of ``atan2`` on every branch (small angles,
the 0.66 reduction, past 45 degrees, past 90 degrees), be continuous across the branch limits,
keep NaN and give atan2's values at the limits.
"""
import math

import numpy as np
import pytest

from origami_ros.model.joint_geometry import angle


def _ulps(got, want):
    return np.abs(got - want) / np.spacing(np.abs(want))


@pytest.mark.parametrize('lo,hi', [(1e-12, 1e-6), (1e-6, 0.5), (0.5, 0.7), (0.7, math.pi / 4),
                                   (math.pi / 4, math.pi / 2), (math.pi / 2, math.pi - 1e-9)])
def test_within_two_ulp_of_atan2(lo, hi):
    rng = np.random.default_rng(3)
    th = rng.uniform(lo, hi, 4000)
    scale = rng.uniform(0.2, 3.0, th.size)        # sn, cs need not be a unit pair
    sn, cs = np.sin(th) * scale, np.cos(th) * scale
    got = np.array([angle(s, c) for s, c in zip(sn, cs)])
    want = np.arctan2(sn, cs)
    assert _ulps(got, want).max() <= 2.0


def test_branch_limits_are_continuous():
    # t = 0.66 (the reduction), sn = |cs| (the swap), cs = 0 (90 degrees)
    for th0 in (math.atan(0.66), math.pi / 4, math.pi / 2, math.pi - math.atan(0.66)):
        th = th0 + np.linspace(-1e-9, 1e-9, 201)
        got = np.array([angle(math.sin(t), math.cos(t)) for t in th])
        assert _ulps(got, np.arctan2(np.sin(th), np.cos(th))).max() <= 2.0
        assert np.all(np.diff(got) >= 0.0)         # increasing through the limit


def test_limits_and_nan():
    assert angle(0.0, 1.0) == 0.0 == math.atan2(0.0, 1.0)
    assert angle(0.0, 0.0) == 0.0
    assert angle(0.0, -1.0) == math.pi
    assert angle(1.0, 0.0) == math.pi / 2
    assert angle(2.0, 1e-300) == math.atan2(2.0, 1e-300)
    assert math.isnan(angle(math.nan, 1.0))
    assert math.isnan(angle(0.0, math.nan))
    assert math.isnan(angle(1.0, math.nan))
