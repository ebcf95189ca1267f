"""The one compiled builder of the arm's segments against the numpy reference (issue 25).

``segment_kernels.arm_segments_exact`` (the segments of the training env's ``arm_collisions``
and of the planner's ``arm_min_distance``) must return ``collision.arm_segments``' segments bit
for bit: both checks compare distances with clearances and margins, so a last-bit difference
could flip a collision or a plan.
"""
import numpy as np
import pytest

from origami_ros.envs.collision import ArmGeometry, arm_segments
from origami_ros.envs.segment_kernels import arm_segments_exact

# poses: the shared fixture of test/unit/conftest.py (solved arms, batch 3 x 80)


def test_segments_are_arm_segments_bit_for_bit(poses):
    """Every bit of numpy's ``arm_segments``: default and own geometry, any batch shape."""
    g = ArmGeometry(r=15.0, plate_thickness=2.0, protrusion=1.5, outline_margin=4.0)
    for geom in (None, g):
        # a non-contiguous batch, one arm without a batch axis, a 2-module arm (3 plates)
        for T in (poses, poses[:, ::3], poses[1, 7], poses[0, :, :3]):
            n = T.shape[-3] - 1
            want = arm_segments(T, geom)
            got = arm_segments_exact(T, geom)
            for w, x in zip(want, got):
                assert x.shape == w.shape == T.shape[:-3] + (6 * n + 3 * (n + 1), 3)
                np.testing.assert_array_equal(x, w)
    # both builders refuse the same shapes with the same message (one shared check)
    for bad in (np.zeros((2, 1, 4, 4)), np.zeros((2, 3, 4, 3)), np.zeros((4, 4))):
        msgs = []
        for build in (arm_segments, arm_segments_exact):
            with pytest.raises(ValueError, match=r'plate_poses: expected shape') as exc:
                build(bad)
            msgs.append(str(exc.value))
        assert msgs[0] == msgs[1] and str(bad.shape) in msgs[0]
