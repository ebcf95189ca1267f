"""``/scene``: a scene as ``visualization_msgs/MarkerArray`` of ``CUBE`` markers (ROS glue).

Reference: ``docs/spec/tasks.md``, "Any scene"; ``docs/scenes.md``. The numbers come from the
ROS-free :func:`origami_ros.envs.scene.scene_to_cubes` / :func:`~origami_ros.envs.scene.
scene_from_cubes`; this module only builds and reads the messages.

A published scene is one ``DELETEALL`` marker (so that RViz and Foxglove drop the boxes of the
previous scene) followed by one ``ADD`` ``CUBE`` per box (namespace ``scene``, ids 0..K-1, frame
``base_link``, pose = centre and turn about z, scale = the box's edge lengths in m: 0 for a
wall). Reading: markers after the last ``DELETEALL`` that are ``ADD`` count; a marker of another
type, frame or a turn about another axis refuses the whole message (:class:`SceneError` with
the reason). QoS: reliable, transient-local, depth 1 (:data:`QOS_SCENE`), so a late subscriber
(a recorder, RViz) gets the current scene.
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import Marker, MarkerArray

from origami_ros.envs.scene import FRAME, Scene, SceneError, scene_from_cubes, scene_to_cubes

__all__ = ['QOS_SCENE', 'SCENE_NS', 'scene_to_marker_array', 'scene_from_marker_array',
           'SceneError']

QOS_SCENE = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
SCENE_NS = 'scene'
SCENE_RGBA = (0.8, 0.1, 0.1, 0.5)


def scene_to_marker_array(scene: Scene, frame_id: str = FRAME,
                          stamp: object = None) -> MarkerArray:
    """The scene as a MarkerArray (module docstring); ``stamp`` a ``builtin_interfaces/Time``."""
    out = MarkerArray()
    clear = Marker()
    clear.action = Marker.DELETEALL
    clear.header.frame_id = frame_id
    clear.ns = SCENE_NS
    out.markers.append(clear)
    for c in scene_to_cubes(scene):
        m = Marker()
        m.header.frame_id = frame_id
        if stamp is not None:
            m.header.stamp = stamp
        m.ns = SCENE_NS
        m.id = int(c['id'])
        m.type = Marker.CUBE
        m.action = Marker.ADD
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v)
                                                                   for v in c['position'])
        q = m.pose.orientation
        q.x, q.y, q.z, q.w = (float(v) for v in c['orientation'])
        m.scale.x, m.scale.y, m.scale.z = (float(v) for v in c['scale'])
        m.color.r, m.color.g, m.color.b, m.color.a = SCENE_RGBA
        out.markers.append(m)
    return out


def scene_from_marker_array(msg: MarkerArray, source: str = '/scene') -> Scene:
    """The scene a MarkerArray describes (module docstring).

    Raises:
        SceneError: a marker that is not an ``ADD`` ``CUBE`` in ``base_link`` turned about z
            only (or a non-finite / negative one), naming it.
    """
    cubes = []
    for m in msg.markers:
        if m.action in (Marker.DELETEALL,):
            cubes = []
            continue
        if m.action == Marker.DELETE:
            cubes = [c for c in cubes if not (c['ns'] == m.ns and c['id'] == m.id)]
            continue
        if m.action != Marker.ADD:
            raise SceneError(f'scene {source}: marker ns {m.ns!r} id {m.id}: action {m.action} '
                             'is not ADD, DELETE or DELETEALL')
        cubes = [c for c in cubes if not (c['ns'] == m.ns and c['id'] == m.id)]
        p, q, s = m.pose.position, m.pose.orientation, m.scale
        cubes.append({'ns': m.ns, 'id': m.id,
                      'type': 'CUBE' if m.type == Marker.CUBE else f'type {m.type}',
                      'frame_id': m.header.frame_id, 'position': (p.x, p.y, p.z),
                      'orientation': (q.x, q.y, q.z, q.w), 'scale': (s.x, s.y, s.z)})
    return scene_from_cubes(cubes, source=source)
