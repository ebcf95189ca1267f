"""Units and the defaults every module shares (no rclpy, no numba).

The package computes in the model's units (mm, rad, model stiffness units); ROS messages carry
SI units (m). Convert at the node's edge: ``value_m = value_mm * MM``, ``value_mm = value_m / MM``.
"""
from __future__ import annotations

__all__ = ['MM', 'D_MAX_MM']

#: one millimetre in metres (mm -> m: multiply; m -> mm: divide)
MM = 1e-3

#: the tendons' displacement range, mm: the spec's ``d_max`` (``config/model.yaml``; a test
#: checks the two agree). The default of every ``d_max_mm`` argument.
D_MAX_MM = 170.0
