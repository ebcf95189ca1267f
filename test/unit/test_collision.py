"""Collision detection (docs/spec/model.md, "Obstacles and collision").

Hand-built geometric cases with known answers, and random cases against an independent reference:
the squared distance between a point of the segment and a point of the rectangle is a convex
quadratic in (s, y, z) over a box, solved exactly by scipy's bounded least squares (BVLS).
"""
import numpy as np
import pytest
from scipy.optimize import lsq_linear

from origami_ros.envs.collision import (
    ArmGeometry,
    Rectangle,
    arm_obstacle_distance,
    arm_segments,
    in_collision,
    min_clearance,
    min_distance,
    obstacle_arrays,
    point_rectangle_distance,
    segment_rectangle_distance,
    segment_rectangle_distance_by_edges,
    segment_segment_distance,
)
from origami_ros.model import ForwardModel

R_JOINT = 17.8979
H = 32.0
PHI = np.deg2rad(10.0)
A_LINK = np.sqrt(2 * R_JOINT**2 * (1 - np.cos(PHI)) + H**2)
B_INI = np.sqrt(2 * R_JOINT**2 * (1 - np.cos(2 * np.pi / 3 - PHI)) + H**2)
R_OUT = R_JOINT + 3.0

RECT = Rectangle(x0=2.0, y_lo=-3.0, y_hi=5.0, z_lo=1.0, z_hi=4.0)


def d(p0, p1, rect=RECT):
    return float(segment_rectangle_distance(np.asarray(p0, float), np.asarray(p1, float), rect))


# ------------------------------------------------------------------ references

def ref_segment_rectangle(p0, p1, rect):
    """Exact distance by bounded linear least squares over (s, y, z) in [0,1]x[y]x[z]."""
    p0 = np.asarray(p0, float)
    p1 = np.asarray(p1, float)
    # p0 + s (p1 - p0) - (x0, y, z)
    A = np.column_stack([p1 - p0, [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    b = np.array([rect.x0, 0.0, 0.0]) - p0
    lb = [0.0, rect.y_lo, rect.z_lo]
    ub = [1.0, rect.y_hi, rect.z_hi]
    if rect.y_lo == rect.y_hi or rect.z_lo == rect.z_hi:
        ub = [u + 1e-300 if u == l else u for u, l in zip(ub, lb)]
    res = lsq_linear(A, b, bounds=(lb, ub), method='bvls', tol=1e-14)
    return float(np.linalg.norm(A @ res.x - b))


def ref_segment_segment(p0, p1, q0, q1):
    A = np.column_stack([np.subtract(p1, p0), -np.subtract(q1, q0)])
    b = np.subtract(q0, p0)
    res = lsq_linear(A, b, bounds=([0, 0], [1, 1]), method='bvls', tol=1e-14)
    return float(np.linalg.norm(A @ res.x - b))


def sampled_segment_rectangle(p0, p1, rect, n=201):
    """Dense sampling: an upper bound of the distance, close to it."""
    s = np.linspace(0, 1, n)
    pts = p0 + s[:, None] * (p1 - p0)
    return float(point_rectangle_distance(pts, rect).min())


def straight_arm(n_modules, phi=PHI):
    """Plate poses of the straight arm from the stacking rule, built by hand."""
    T = np.tile(np.eye(4), (n_modules + 1, 1, 1))
    ang = 0.0
    for j in range(1, n_modules + 1):
        ang += phi if j % 2 == 1 else -phi
        c, s = np.cos(ang), np.sin(ang)
        T[j, :2, :2] = [[c, -s], [s, c]]
        # base 3.5 + j modules of h + (j-1) gaps of 5.5 + 2 up to plate j's bottom face
        T[j, 2, 3] = 3.5 + H * j + 5.5 * (j - 1) + 2.0
    return T


# ------------------------------------------------------------------ hand-built cases

class TestHandBuilt:
    def test_touching_from_the_front(self):
        # segment ends exactly on the face
        assert d([0, 0, 2], [2, 0, 2]) == 0.0
        assert in_collision_segment([0, 0, 2], [2, 0, 2])

    def test_touching_corner_and_edge(self):
        assert d([2, 5, 4], [5, 9, 9]) == 0.0          # end point on the corner
        assert d([2, 5, 0], [2, 5, 10]) == 0.0         # along the edge line, in plane
        assert d([1, 5, 2], [3, 5, 2]) == 0.0          # crosses the plane on the edge y = y_hi

    def test_miss_by_a_hair(self):
        eps = 1e-6
        # perpendicular approach, stopping just beyond / just inside the clearance
        assert d([-5, 0, 2], [1.0 - eps, 0, 2]) == pytest.approx(1 + eps, abs=1e-12)
        assert not in_collision_segment([-5, 0, 2], [1.0 - eps, 0, 2])
        assert in_collision_segment([-5, 0, 2], [1.0 + eps, 0, 2])
        # segment parallel to the edge y = y_hi, in the plane, 1 mm + eps outside
        assert d([2, 6 + eps, -10], [2, 6 + eps, 10]) == pytest.approx(1 + eps, abs=1e-12)
        assert not in_collision_segment([2, 6 + eps, -10], [2, 6 + eps, 10])
        assert in_collision_segment([2, 6 - eps, -10], [2, 6 - eps, 10])
        # skew segment passing over the corner (y_hi, z_hi) at a distance 1 + eps
        n = np.array([0.0, 1.0, 1.0]) / np.sqrt(2.0)
        c = np.array([2.0, 5.0, 4.0]) + (1 + eps) * n
        u = np.array([1.0, 0.0, 0.0])  # perpendicular to n and to the corner's normal cone span
        assert d(c - 3 * u, c + 3 * u) == pytest.approx(1 + eps, abs=1e-12)
        assert not in_collision_segment(c - 3 * u, c + 3 * u)
        c2 = np.array([2.0, 5.0, 4.0]) + (1 - eps) * n
        assert in_collision_segment(c2 - 3 * u, c2 + 3 * u)
        # exactly at the clearance: not a collision (strictly closer collides)
        assert d([-5, 0, 2], [1.0, 0, 2]) == 1.0
        assert not in_collision_segment([-5, 0, 2], [1.0, 0, 2])

    def test_crossing_the_edge(self):
        # pierces the plane just inside / just outside the edge z = z_hi
        assert d([0, 0, 3.999], [4, 0, 3.999]) == 0.0
        assert d([0, 0, 4.5], [4, 0, 4.5]) == pytest.approx(0.5, abs=1e-12)
        # oblique crossing of the plane outside, closest to the edge y = y_lo
        assert d([0, -4, 2], [4, -4, 3]) == pytest.approx(1.0, abs=1e-12)
        # crossing the plane outside while the line's closest approach is to an edge interior:
        # segment perpendicular to the edge z = z_lo, in the plane x = 2 + t, direction (1, 0, -1)
        p0, p1 = np.array([1.0, 0.0, 0.0]), np.array([3.0, 0.0, -2.0])
        # closest point of the line to the edge point (2, 0, 1): line x - 1 = -(z) -> distance
        assert d(p0, p1) == pytest.approx(ref_segment_rectangle(p0, p1, RECT), abs=1e-12)
        assert d(p0, p1) == pytest.approx(np.sqrt(2.0), abs=1e-12)

    def test_lying_in_the_plane(self):
        # inside
        assert d([2, 0, 2], [2, 1, 3]) == 0.0
        # outside, parallel to the border
        assert d([2, -10, 6], [2, 10, 6]) == pytest.approx(2.0, abs=1e-12)
        # outside, pointing at a corner
        assert d([2, 8, 8], [2, 6, 6]) == pytest.approx(np.hypot(1, 2), abs=1e-12)
        # overlapping the border: one end inside, one outside
        assert d([2, 0, 2], [2, 0, 20]) == 0.0
        # across the rectangle, both ends outside
        assert d([2, -10, 2.5], [2, 10, 2.5]) == 0.0
        # across a corner region without touching it
        assert d([2, 4, 6], [2, 7, 3]) == pytest.approx(ref_segment_rectangle(
            [2, 4, 6], [2, 7, 3], RECT), abs=1e-12)
        assert d([2, 4, 6], [2, 7, 3]) > 0

    def test_perpendicular_piercing(self):
        assert d([-10, 0, 2], [10, 0, 2]) == 0.0
        assert d([10, 1, 2], [-10, 1, 2]) == 0.0
        # piercing outside: distance in the plane to the border
        assert d([-10, 8, 2], [10, 8, 2]) == pytest.approx(3.0, abs=1e-12)
        assert d([-10, 8, 8], [10, 8, 8]) == pytest.approx(5.0, abs=1e-12)

    def test_parallel_above(self):
        # parallel to the plane over the rectangle: its offset
        assert d([5, -1, 2], [5, 3, 3]) == pytest.approx(3.0, abs=1e-12)
        assert d([-0.5, -10, 2], [-0.5, 10, 2]) == pytest.approx(2.5, abs=1e-12)
        # parallel to the plane, beside the rectangle
        assert d([5, 7, -10], [5, 7, 10]) == pytest.approx(np.hypot(3, 2), abs=1e-12)

    def test_degenerate_segments(self):
        assert d([2, 0, 2], [2, 0, 2]) == 0.0
        assert d([4, 0, 2], [4, 0, 2]) == pytest.approx(2.0, abs=1e-12)
        assert d([2, 8, 8], [2, 8, 8]) == pytest.approx(5.0, abs=1e-12)
        assert d([0, 8, 0], [0, 8, 0]) == pytest.approx(np.sqrt(4 + 9 + 1), abs=1e-12)
        # degenerate rectangle (a segment) and a degenerate segment
        line = Rectangle(0, -1, 1, 0, 0)
        assert d([0, 0, 1], [0, 0, 1], line) == pytest.approx(1.0, abs=1e-12)
        assert d([-1, 0, 0], [1, 0, 0], line) == 0.0

    def test_shapes_and_broadcasting(self):
        rng = np.random.default_rng(0)
        p0 = rng.normal(size=(4, 5, 3))
        p1 = rng.normal(size=(4, 5, 3))
        out = segment_rectangle_distance(p0, p1, RECT)
        assert out.shape == (4, 5)
        obs = obstacle_arrays([RECT, Rectangle(0, 0, 1, 0, 1)])
        out2 = segment_rectangle_distance(p0[..., None, :], p1[..., None, :], obs)
        assert out2.shape == (4, 5, 2)
        np.testing.assert_allclose(out2[..., 0], out, rtol=0, atol=0)
        with pytest.raises(ValueError):
            segment_rectangle_distance(p0[..., :2], p1[..., :2], RECT)
        with pytest.raises(ValueError):
            Rectangle(0, 1, 0, 0, 1)


def in_collision_segment(p0, p1, rect=RECT, clearance=1.0):
    return d(p0, p1, rect) < clearance


# ------------------------------------------------------------------ random vs reference

def _random_segments(rng, n, rect):
    """Segments spread around the rectangle, with many special configurations."""
    centre = np.array([rect.x0, 0.5 * (rect.y_lo + rect.y_hi), 0.5 * (rect.z_lo + rect.z_hi)])
    p0 = centre + rng.normal(scale=4.0, size=(n, 3))
    p1 = p0 + rng.normal(scale=4.0, size=(n, 3))
    kind = rng.integers(0, 6, size=n)
    p0[kind == 1, 0] = rect.x0                       # in the plane
    p1[kind == 1, 0] = rect.x0
    same = kind == 2                                  # parallel to the plane
    p1[same, 0] = p0[same, 0]
    p1[kind == 3] = p0[kind == 3]                     # zero length
    short = kind == 4                                 # short segments near the border
    p1[short] = p0[short] + rng.normal(scale=0.05, size=(short.sum(), 3))
    return p0, p1


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_random_segments_against_bvls(seed):
    rng = np.random.default_rng(seed)
    rect = Rectangle(x0=rng.normal(), y_lo=-2.0, y_hi=3.0 + rng.random(), z_lo=-1.0, z_hi=1.5)
    p0, p1 = _random_segments(rng, 400, rect)
    got = segment_rectangle_distance(p0, p1, rect)
    ref = np.array([ref_segment_rectangle(a, b, rect) for a, b in zip(p0, p1)])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)
    # the second exact method (end points + border edges) agrees too
    np.testing.assert_allclose(segment_rectangle_distance_by_edges(p0, p1, rect), got,
                               rtol=0, atol=1e-9)
    # sampling gives an upper bound close to the exact value
    samp = np.array([sampled_segment_rectangle(a, b, rect) for a, b in zip(p0[:100], p1[:100])])
    seglen = np.linalg.norm(p1[:100] - p0[:100], axis=-1)
    assert np.all(got[:100] <= samp + 1e-12)
    assert np.all(samp - got[:100] <= seglen / 200 + 1e-12)
    assert np.mean(got == 0.0) > 0.02   # the sample includes touching / piercing segments


def test_segment_segment_against_bvls():
    rng = np.random.default_rng(5)
    n = 300
    p0, p1, q0, q1 = (rng.normal(size=(n, 3)) for _ in range(4))
    p1[:30] = p0[:30]                                  # point vs segment
    q1[30:60] = q0[30:60]
    q1[60:90] = q0[60:90]                               # point vs point
    p1[60:90] = p0[60:90]
    q1[90:150] = q0[90:150] + 0.7 * (p1[90:150] - p0[90:150])   # parallel
    q1[150:180] = q0[150:180] + (p1[150:180] - p0[150:180]) + 1e-9 * rng.normal(size=(30, 3))
    got = segment_segment_distance(p0, p1, q0, q1)
    ref = np.array([ref_segment_segment(*x) for x in zip(p0, p1, q0, q1)])
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-9)


# ------------------------------------------------------------------ the arm

class TestArm:
    def test_segment_count_and_lengths_straight(self):
        for n in (4, 5):
            p0, p1 = arm_segments(straight_arm(n))
            assert p0.shape == p1.shape == (6 * n + 3 * (n + 1), 3)
            lengths = np.linalg.norm(p1 - p0, axis=-1)
            for j in range(n):
                np.testing.assert_allclose(lengths[6 * j:6 * j + 3], A_LINK, atol=1e-9)
                np.testing.assert_allclose(lengths[6 * j + 3:6 * j + 6], B_INI, atol=1e-9)
            np.testing.assert_allclose(lengths[6 * n:], np.sqrt(3) * R_OUT, atol=1e-9)

    def test_straight_arm_segment_heights(self):
        n = 4
        p0, p1 = arm_segments(straight_arm(n))
        # links run from z = 3.5 + 37.5 (j-1) to that + 32
        for j in range(n):
            np.testing.assert_allclose(p0[6 * j:6 * j + 6, 2], 3.5 + 37.5 * j, atol=1e-12)
            np.testing.assert_allclose(p1[6 * j:6 * j + 6, 2], 35.5 + 37.5 * j, atol=1e-12)
        # outlines at the plates' mid-planes, 0.75 mm above z = 37.5 j
        outline = p0[6 * n:].reshape(n + 1, 3, 3)
        np.testing.assert_allclose(
            outline[..., 2], np.repeat(37.5 * np.arange(n + 1)[:, None] + 0.75, 3, axis=1),
            atol=1e-12)
        # vertices aligned with the joint points: base vertex 1 on +x, plate 1 turned by phi
        np.testing.assert_allclose(outline[0, 0], [R_OUT, 0, 0.75], atol=1e-12)
        np.testing.assert_allclose(outline[1, 0, :2], R_OUT * np.array([np.cos(PHI), np.sin(PHI)]),
                                   atol=1e-12)
        # straight links are vertical in projection only for the verticals' ends on the circle
        np.testing.assert_allclose(np.linalg.norm(p0[:6, :2], axis=-1), R_JOINT, atol=1e-12)

    def test_diagonals_follow_the_handedness(self):
        p0, p1 = arm_segments(straight_arm(2))
        ang = lambda v: np.degrees(np.arctan2(v[..., 1], v[..., 0]))  # noqa: E731
        # module 1 (CCW), face 1: P_2 (120 deg) to Q_1 (0 + 10 deg)
        assert ang(p0[3]) == pytest.approx(120.0)
        assert ang(p1[3]) == pytest.approx(10.0)
        # module 2 (CW), face 1: P_1 (10 deg) to Q_2 (120 deg)
        assert ang(p0[9]) == pytest.approx(10.0)
        assert ang(p1[9]) == pytest.approx(120.0)

    def test_straight_arm_near_a_wall(self):
        T = straight_arm(4)
        eps = 1e-6
        # +x: the outline vertex 1 of the base (and of plates 2, 4) lies at x = r + 3, y = 0
        for gap, hit in ((1 + eps, False), (1 - eps, True), (3.0, False), (0.0, True)):
            wall = Rectangle(R_OUT + gap, -5, 5, -10, 200)
            assert min_distance(T, [wall]) == pytest.approx(gap, abs=1e-12)
            assert bool(in_collision(T, [wall])) is hit
            assert min_clearance(T, [wall]) == pytest.approx(gap - 1.0, abs=1e-12)
        # -x: the outline edge 2-3 of the unturned plates lies at x = -(r + 3) / 2
        wall = Rectangle(-R_OUT / 2 - 2.5, -30, 30, 60, 80)   # around plate 2 (z = 75.75)
        assert min_distance(T, [wall]) == pytest.approx(2.5, abs=1e-12)
        # a wall far above the tip, and its clearance from the last plate's outline
        wall = Rectangle(R_OUT, -5, 5, 200, 250)
        assert min_distance(T, [wall]) == pytest.approx(200 - 150.75, abs=1e-12)
        # a wall the arm passes through
        assert bool(in_collision(T, [Rectangle(0.0, -30, 30, 40, 80)]))
        # ... but its hollow centre line is free
        assert min_distance(T, [Rectangle(0.0, -1, 1, 50, 60)]) > 5.0
        # several obstacles: the nearest counts; none: never a collision
        obs = [Rectangle(R_OUT + 5, -5, 5, -10, 200), Rectangle(R_OUT + 0.5, -5, 5, -10, 200)]
        assert min_distance(T, obs) == pytest.approx(0.5, abs=1e-12)
        assert not bool(in_collision(T, []))
        assert min_distance(T, []) == np.inf

    def test_arm_distance_against_reference_and_batch(self):
        rng = np.random.default_rng(3)
        T0 = straight_arm(5)
        # a batch of rigidly moved straight arms (valid rigid shapes for the check)
        B = 6
        Ts = np.empty((B,) + T0.shape)
        for i in range(B):
            q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            q *= np.sign(np.linalg.det(q))
            G = np.eye(4)
            G[:3, :3] = q
            G[:3, 3] = rng.normal(scale=20, size=3)
            Ts[i] = G @ T0
        obs = [Rectangle(-25, -30, 30, 0, 50), Rectangle(-60, -30, 30, 135, 200)]
        dist = arm_obstacle_distance(Ts, obs)
        assert dist.shape == (B, 48, 2)
        p0, p1 = arm_segments(Ts)
        for i in range(B):
            for k, rect in enumerate(obs):
                ref = [ref_segment_rectangle(a, b, rect) for a, b in zip(p0[i], p1[i])]
                np.testing.assert_allclose(dist[i, :, k], ref, atol=1e-9)
        md = min_distance(Ts, obs)
        np.testing.assert_allclose(md, dist.min(axis=(-2, -1)))
        np.testing.assert_array_equal(in_collision(Ts, obs), md < 1.0)
        # batch result equals one-by-one
        for i in range(B):
            assert min_distance(Ts[i], obs) == md[i]

    def test_pruned_checks_match_the_full_distance_matrix(self):
        """min_distance / in_collision skip far segments; at the threshold they still agree."""
        rng = np.random.default_rng(11)
        T0 = straight_arm(5)
        B = 40
        Ts = np.empty((B,) + T0.shape)
        for i in range(B):
            q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            q *= np.sign(np.linalg.det(q))
            G = np.eye(4)
            G[:3, :3] = q
            G[:3, 3] = rng.normal(scale=40, size=3)
            Ts[i] = G @ T0
        obs = [Rectangle(-25, -30, 30, 0, 50), Rectangle(-60, -30, 30, 135, 200),
               Rectangle(10, -5, 5, -20, 20)]
        full = arm_obstacle_distance(Ts, obs).min(axis=(-2, -1))
        md = min_distance(Ts, obs)
        np.testing.assert_array_equal(md, full)
        for i in range(B):
            c = full[i]
            if c > 1e-6:
                assert bool(in_collision(Ts[i], obs, clearance=c * (1 + 1e-9)))
                assert not bool(in_collision(Ts[i], obs, clearance=c * (1 - 1e-9)))
                assert not bool(in_collision(Ts[i], obs, clearance=c))
            np.testing.assert_array_equal(in_collision(Ts, obs, clearance=5.0), full < 5.0)

    def test_geometry_from_config_and_overrides(self):
        g = ArmGeometry.from_config()
        assert g == ArmGeometry()
        T = straight_arm(4)
        p0, _ = arm_segments(T, ArmGeometry(outline_margin=5.0))
        np.testing.assert_allclose(p0[24], [R_JOINT + 5, 0, 0.75], atol=1e-12)
        wall = Rectangle(R_OUT + 1.5, -5, 5, -10, 200)
        assert bool(in_collision(T, [wall], clearance=2.0))
        assert not bool(in_collision(T, [wall]))
        with pytest.raises(ValueError):
            arm_segments(np.eye(4))


def test_model_plate_poses():
    """The model's plate poses: vertical links of length a, diagonals equal to its chords."""
    fm = ForwardModel(n_modules=4)
    S = np.array([1.37, 1.65, 0.66, 1.30, 0.64, 0.97, 0.68, 2.28, 0.76, 0.42, 1.23, 1.06])
    eq = fm.solve(np.array([60.0, 20.0, 5.0]), S)
    p0, p1 = arm_segments(eq.plate_poses)
    lengths = np.linalg.norm(p1 - p0, axis=-1)[:24].reshape(4, 6)
    np.testing.assert_allclose(lengths[:, :3], A_LINK, atol=1e-6)
    np.testing.assert_allclose(lengths[:, 3:], eq.chords, atol=1e-6)
