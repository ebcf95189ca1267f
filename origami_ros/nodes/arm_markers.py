"""The arm's RViz markers (``/markers``) and its state messages, shared by the arm backends.

``sim_node`` and ``hardware_node`` draw the same markers (links, plates, obstacles, goal) from a
:class:`~origami_ros.sim.simulator.Simulator`-like object (``segments()``, ``obstacles``,
``goal_mm``); every backend publishes its state through :func:`publish_arm_state`, so their
messages cannot drift apart (``docs/arm_contract.md``).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from geometry_msgs.msg import Point, PoseStamped
from std_msgs.msg import Bool, ColorRGBA, Float64MultiArray
from visualization_msgs.msg import Marker, MarkerArray

from origami_ros.envs.collision import box_poses
from origami_ros.nodes.arm_common import joint_state, plate_array, pose_msg, vsj_array_layout
from origami_ros.units import MM

__all__ = ['arm_markers', 'publish_arm_state', 'publish_tip_pose']


def publish_tip_pose(node: Any, stamp: Any, frame: str, tip_T: np.ndarray) -> None:
    """Publish ``/tip_pose`` (``tip_T``, 4x4 mm) on ``node.pub_tip``.

    The latency-critical message, so a backend can send it before it builds the others
    (``publish_arm_state(..., tip_T=None)`` then). One ``PoseStamped`` per node is filled and
    reused: ``publish`` serializes it before it returns.
    """
    tip = getattr(node, '_tip_msg', None)
    if tip is None:
        tip = node._tip_msg = PoseStamped()
    tip.header.stamp, tip.header.frame_id = stamp, frame
    pose_msg(tip_T, out=tip.pose)
    node.pub_tip.publish(tip)


def publish_arm_state(node: Any, stamp: Any, frame: str, *, tip_T: np.ndarray | None,
                      plate_poses: Any, displacement_mm: Any, fold_angles: Any,
                      joint_stiffness: Any, tension: Any, command_mm: Any, stiffness: Any,
                      temperature_c: Any, collided: bool) -> None:
    """Publish the contract's state topics on the node's ``create_state_publishers`` publishers.

    ``/tip_pose`` (``tip_T``, 4x4 mm; None: already published by :func:`publish_tip_pose`),
    ``/joint_states`` (the displacements, fold angles, the stiffness times fold angle as
    efforts, tensions, the applied command), ``/plate_poses``, ``/vsj_stiffness``
    (``stiffness``), ``/vsj_temperature`` and ``/collision``, in that order.
    """
    n = len(np.asarray(stiffness).reshape(-1)) // 3
    if tip_T is not None:
        publish_tip_pose(node, stamp, frame, tip_T)
    node.pub_js.publish(joint_state(stamp, frame, n, displacement_mm, fold_angles,
                                    joint_stiffness, tension, command_mm))
    node.pub_plates.publish(plate_array(stamp, frame, plate_poses))
    for pub, values in ((node.pub_stiff, stiffness), (node.pub_temp, temperature_c)):
        m = vsj_array_layout(Float64MultiArray(), n)
        m.data = np.asarray(values, float).reshape(-1).tolist()
        pub.publish(m)
    node.pub_coll.publish(Bool(data=bool(collided)))


def _marker(stamp: Any, frame: str, ns: str, mid: int, mtype: int, rgba: tuple) -> Marker:
    m = Marker()
    m.header.stamp, m.header.frame_id = stamp, frame
    m.ns, m.id, m.type, m.action = ns, mid, mtype, Marker.ADD
    m.pose.orientation.w = 1.0
    m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    m.frame_locked = True
    return m


def _lines(m: Marker, a: np.ndarray, b: np.ndarray) -> Marker:
    pts = []
    for u, v in zip(a, b):
        pts.append(Point(x=float(u[0]) * MM, y=float(u[1]) * MM, z=float(u[2]) * MM))
        pts.append(Point(x=float(v[0]) * MM, y=float(v[1]) * MM, z=float(v[2]) * MM))
    m.points = pts
    return m


def arm_markers(sim: Any, n_modules: int, stamp: Any, frame: str,
                delete_all: bool) -> MarkerArray:
    """The arm's links and plates, the obstacles and the goal as RViz markers (m).

    Args:
        sim: the simulated (or estimated) arm: ``segments()``, ``obstacles`` (box rows),
            ``goal_mm`` (or None).
        n_modules: the arm's modules (the first ``6 N`` segments are links).
        stamp: the header stamp.
        frame: the header frame.
        delete_all: start with a ``DELETEALL`` marker (the obstacles changed).
    """
    out = MarkerArray()
    if delete_all:
        d = Marker()
        d.header.stamp, d.header.frame_id = stamp, frame
        d.action = Marker.DELETEALL
        out.markers.append(d)
    p0, p1 = sim.segments()
    n_links = 6 * n_modules if p0.shape[0] >= 6 * n_modules else p0.shape[0]
    links = _marker(stamp, frame, 'links', 0, Marker.LINE_LIST, (0.9, 0.6, 0.1, 1.0))
    links.scale.x = 0.002  # 2 mm line width (link diameter)
    out.markers.append(_lines(links, p0[:n_links], p1[:n_links]))
    if p0.shape[0] > n_links:
        plates = _marker(stamp, frame, 'plates', 0, Marker.LINE_LIST, (0.3, 0.5, 0.9, 1.0))
        plates.scale.x = 0.0015
        out.markers.append(_lines(plates, p0[n_links:], p1[n_links:]))
    for i, (c, size, yaw) in enumerate(zip(*box_poses(sim.obstacles))):
        m = _marker(stamp, frame, 'obstacles', i, Marker.CUBE, (0.8, 0.1, 0.1, 0.5))
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) * MM for v in c)
        m.pose.orientation.z, m.pose.orientation.w = math.sin(0.5 * yaw), math.cos(0.5 * yaw)
        # a wall (0 thick) is drawn 0.5 mm thick (/scene carries the exact sizes)
        m.scale.x, m.scale.y, m.scale.z = (0.0005 if v == 0.0 else max(float(v) * MM, 1e-4)
                                           for v in size)
        out.markers.append(m)
    if sim.goal_mm is not None:
        g = _marker(stamp, frame, 'goal', 0, Marker.SPHERE, (0.1, 0.8, 0.2, 0.8))
        g.pose.position.x, g.pose.position.y, g.pose.position.z = \
            (float(v) * MM for v in sim.goal_mm)
        g.scale.x = g.scale.y = g.scale.z = 0.005
        out.markers.append(g)
    return out
