"""Inverse design for any goal: a stiffness and a tendon path from the forward model (no rclpy).

See :mod:`origami_ros.design.planner` for the method.
"""
from .library import DesignLibrary, build_library, load_library
from .planner import ReachPlan, check_goal, plan_reach
from .tendon_paths import check_path, simulate_paths, waypoint_path

__all__ = ['DesignLibrary', 'ReachPlan', 'build_library', 'check_goal', 'check_path',
           'load_library', 'plan_reach', 'simulate_paths', 'waypoint_path']
