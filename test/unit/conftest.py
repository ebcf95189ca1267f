"""Fixtures shared by the unit tests.

``poses``: plate poses of solved 5-module arms (tendons pulled up to 120 mm, stiffness drawn
in [0.4, 2.5]), batch 3 x 80: the input of the compiled segment and clearance kernels' tests
(``test_segment_kernels.py``, ``test_clearance_kernels.py``). A test module that defines its
own ``poses`` uses that one.
"""
import numpy as np
import pytest

from origami_ros.model import ForwardModel


@pytest.fixture(scope='module')
def poses():
    """Plate poses of 5-module arms (solved, tendons pulled up to 120 mm), batch 3 x 80."""
    rng = np.random.default_rng(7)
    m = ForwardModel(n_modules=5)
    D = rng.uniform(0.0, 120.0, (240, 3)) * rng.uniform(0.0, 1.0, (240, 1))
    S = rng.uniform(0.4, 2.5, (240, 15))
    return m.solve_batch(D, S).plate_poses.reshape(3, 80, 6, 4, 4)
