"""Inverse design for any goal: a stiffness and a tendon path from the forward model (no rclpy).

See :mod:`origami_ros.design.planner` for the method. The names below are imported on first
use (PEP 562), so that ``origami_ros.design.goal_rules`` and the like load without the planner
and its model kernels (a CLI's ``--help`` stays fast).
"""
from __future__ import annotations

from origami_ros.lazy import lazy_exports

_NAMES = {'DesignLibrary': 'library', 'build_library': 'library', 'load_library': 'library',
          'check_path': 'tendon_paths', 'simulate_paths': 'tendon_paths',
          'waypoint_path': 'tendon_paths',
          'ReachPlan': 'planner', 'check_goal': 'planner', 'plan_reach': 'planner'}

__all__ = ['DesignLibrary', 'ReachPlan', 'build_library', 'check_goal', 'check_path',
           'load_library', 'plan_reach', 'simulate_paths', 'waypoint_path']


__getattr__, __dir__ = lazy_exports(__name__, _NAMES, globals())
