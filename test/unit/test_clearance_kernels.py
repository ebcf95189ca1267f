"""The planner's compiled clearance against the numpy reference it replaced (issue 25).

``clearance_kernels.arm_min_distance`` must give ``collision.min_distance``'s values bit for
bit (``simulate_paths`` compares its path clearances with margins, so a last-bit difference
could flip a plan): on solved arms bent every way near task walls, a turned box, a plate the
arm pierces, an obstacle far away, with a geometry of its own, without obstacles and for a
pose that is not finite. (Its segments' builder, shared with the training env's check:
``test_segment_kernels.py``.)
"""
import numpy as np
import pytest

from origami_ros.envs.boxes import Box
from origami_ros.envs.clearance_kernels import arm_min_distance
from origami_ros.envs.collision import ArmGeometry, min_distance
from origami_ros.envs.tasks import load_task

BOXES = [Box((-25.0, 0.0, 25.0), (0.0, 60.0, 50.0)),
         Box((30.0, 10.0, 90.0), (14.0, 30.0, 40.0), yaw_deg=30.0),
         Box((0.0, 0.0, 150.0), (80.0, 80.0, 0.0)),
         Box((500.0, 0.0, 0.0), (1.0, 1.0, 1.0))]


# poses: the shared fixture of test/unit/conftest.py (solved arms, batch 3 x 80)


@pytest.mark.parametrize('obstacles', ['one_obstacle', 'two_obstacles', 'boxes', 'one box'])
def test_equals_min_distance_bit_for_bit(poses, obstacles):
    obs = {'boxes': BOXES, 'one box': BOXES[1]}.get(obstacles)
    if obs is None:
        obs = load_task(obstacles).obstacles
    want = min_distance(poses, obs)
    got = arm_min_distance(poses, obs)
    assert got.shape == want.shape == (3, 80)
    np.testing.assert_array_equal(got, want)
    assert np.isfinite(want).all() and want.min() < 5.0 < want.max()   # near and far arms


def test_own_geometry_and_no_obstacles(poses):
    g = ArmGeometry(r=15.0, plate_thickness=2.0, protrusion=1.5, outline_margin=4.0)
    np.testing.assert_array_equal(arm_min_distance(poses, BOXES, g), min_distance(poses, BOXES, g))
    assert np.all(arm_min_distance(poses, []) == np.inf)
    assert arm_min_distance(poses[0, 0], BOXES).shape == ()


def test_pierced_plate_is_zero_and_a_bad_pose_is_nan(poses):
    T = poses[0, :4].copy()
    mid = 0.5 * (T[0, 2, :3, 3] + T[0, 3, :3, 3])
    T[0, :, :3, 3] += [0.0, 0.0, 150.0] - mid    # module 3 moved through the plate box
    T[1, 2, 0, 3] = np.nan
    got = arm_min_distance(T, BOXES)
    assert got[0] == 0.0 == min_distance(T[:1], BOXES)[0]
    assert np.isnan(got[1]) and np.isnan(min_distance(T[1:2], BOXES)[0])
    np.testing.assert_array_equal(got[2:], min_distance(T[2:], BOXES))
