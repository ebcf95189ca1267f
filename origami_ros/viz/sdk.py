"""Scene dicts (:mod:`origami_ros.viz.scene`) as Foxglove SDK messages (protobuf).

The live view logs ``foxglove.SceneUpdate`` and ``foxglove.FrameTransforms`` through the SDK's
typed channels, which encode them as protobuf with the SDK's schemas. The dicts use the ROS 2
field layout; the only difference to the protobuf one is the time stamps (``nanosec`` ->
``nsec``).
"""
from __future__ import annotations

from foxglove.messages import (
    Color,
    CubePrimitive,
    Duration,
    FrameTransform,
    FrameTransforms,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Timestamp,
    Vector3,
)

__all__ = ['scene_update', 'frame_transforms']

_LINE_TYPES = {0: LinePrimitiveLineType.LineStrip, 1: LinePrimitiveLineType.LineLoop,
               2: LinePrimitiveLineType.LineList}


def _time(d: dict) -> Timestamp:
    return Timestamp(sec=int(d['sec']), nsec=int(d['nanosec']))


def _color(d: dict) -> Color:
    return Color(r=d['r'], g=d['g'], b=d['b'], a=d['a'])


def _quat(d: dict) -> Quaternion:
    return Quaternion(x=d['x'], y=d['y'], z=d['z'], w=d['w'])


def _vec(d: dict) -> Vector3:
    return Vector3(x=d['x'], y=d['y'], z=d['z'])


def _pose(d: dict) -> Pose:
    return Pose(position=_vec(d['position']), orientation=_quat(d['orientation']))


def _shape(cls: type, d: dict) -> CubePrimitive | SpherePrimitive:
    return cls(pose=_pose(d['pose']), size=_vec(d['size']), color=_color(d['color']))


def _line(d: dict) -> LinePrimitive:
    return LinePrimitive(type=_LINE_TYPES[int(d['type'])], pose=_pose(d['pose']),
                         thickness=d['thickness'], scale_invariant=d['scale_invariant'],
                         points=[Point3(x=p['x'], y=p['y'], z=p['z']) for p in d['points']],
                         color=_color(d['color']), colors=[_color(c) for c in d['colors']],
                         indices=list(d['indices']))


def _entity(d: dict) -> SceneEntity:
    lt = d['lifetime']
    return SceneEntity(timestamp=_time(d['timestamp']), frame_id=d['frame_id'], id=d['id'],
                       lifetime=Duration(sec=int(lt['sec']), nsec=int(lt['nanosec'])),
                       frame_locked=d['frame_locked'],
                       metadata=[KeyValuePair(key=m['key'], value=m['value'])
                                 for m in d['metadata']],
                       cubes=[_shape(CubePrimitive, c) for c in d['cubes']],
                       spheres=[_shape(SpherePrimitive, s) for s in d['spheres']],
                       lines=[_line(ln) for ln in d['lines']])


def scene_update(d: dict) -> SceneUpdate:
    """A scene dict as the SDK's ``SceneUpdate`` (cubes, spheres and lines are converted).

    Args:
        d: from :meth:`origami_ros.viz.scene.ArmScene.scene_update`.

    Returns:
        The SDK message.
    """
    return SceneUpdate(entities=[_entity(e) for e in d['entities']])


def frame_transforms(items: list[dict]) -> FrameTransforms:
    """Transform dicts as the SDK's ``FrameTransforms``.

    Args:
        items: from :meth:`origami_ros.viz.scene.ArmScene.frame_transforms`.

    Returns:
        The SDK message.
    """
    return FrameTransforms(transforms=[FrameTransform(
        timestamp=_time(t['timestamp']), parent_frame_id=t['parent_frame_id'],
        child_frame_id=t['child_frame_id'], translation=_vec(t['translation']),
        rotation=_quat(t['rotation'])) for t in items])
