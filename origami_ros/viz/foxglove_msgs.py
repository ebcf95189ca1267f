"""``foxglove_msgs`` ROS 2 message types, derived from the Foxglove SDK's own schemas.

Recordings stay in the ROS 2 profile (every channel CDR with a ``ros2msg`` schema, so
``ros2 bag info``, ``rosbags`` and ``origami-bag-info`` read all of them), so the 3-D scene is
written as ``foxglove_msgs/msg/SceneUpdate``: the ROS 2 form of ``foxglove.SceneUpdate`` that
Foxglove's 3-D panel reads like the protobuf one. There is no ``foxglove_msgs`` wheel on PyPI;
the definitions are generated here from the protobuf descriptors the ``foxglove-sdk`` package
ships (``SceneUpdate.get_schema()``), with the rules of Foxglove's own ROS 2 schemas:

* ``foxglove.Pose`` / ``Vector3`` / ``Point3`` / ``Quaternion`` are ``geometry_msgs/Pose`` /
  ``Vector3`` / ``Point`` / ``Quaternion``; ``google.protobuf.Timestamp`` / ``Duration`` are
  ``builtin_interfaces/Time`` / ``Duration`` (fields ``sec``, ``nanosec``);
* other ``foxglove.X`` are ``foxglove_msgs/X``; ``double`` is ``float64``, ``fixed32`` /
  ``uint32`` ``uint32``, ``bytes`` ``uint8[]``; an enum is a ``uint8`` with one constant per
  value; ``repeated`` is an unbounded array.

:func:`register` adds them to ``rosbags``' typestore
(:data:`origami_ros.recording.msgdefs.TYPESTORE`), after which the recording code writes,
hashes and reads them like any standard type.
"""
from __future__ import annotations

import functools

from foxglove.messages import SceneUpdate
from google.protobuf import descriptor_pb2

from origami_ros.recording.msgdefs import TYPESTORE, register_msg

__all__ = ['SCENE_UPDATE', 'register', 'msg_texts']

SCENE_UPDATE = 'foxglove_msgs/msg/SceneUpdate'

_MAPPED = {'.foxglove.Pose': 'geometry_msgs/Pose', '.foxglove.Vector3': 'geometry_msgs/Vector3',
           '.foxglove.Point3': 'geometry_msgs/Point',
           '.foxglove.Quaternion': 'geometry_msgs/Quaternion',
           '.google.protobuf.Timestamp': 'builtin_interfaces/Time',
           '.google.protobuf.Duration': 'builtin_interfaces/Duration'}
_FDP = descriptor_pb2.FieldDescriptorProto
_SCALARS = {_FDP.TYPE_DOUBLE: 'float64', _FDP.TYPE_FLOAT: 'float32', _FDP.TYPE_BOOL: 'bool',
            _FDP.TYPE_STRING: 'string', _FDP.TYPE_UINT32: 'uint32', _FDP.TYPE_FIXED32: 'uint32',
            _FDP.TYPE_INT32: 'int32', _FDP.TYPE_SINT32: 'int32', _FDP.TYPE_SFIXED32: 'int32',
            _FDP.TYPE_UINT64: 'uint64', _FDP.TYPE_FIXED64: 'uint64', _FDP.TYPE_INT64: 'int64',
            _FDP.TYPE_SINT64: 'int64', _FDP.TYPE_SFIXED64: 'int64'}


def _field_type(f: descriptor_pb2.FieldDescriptorProto) -> str:
    if f.type == _FDP.TYPE_MESSAGE:
        typ = _MAPPED.get(f.type_name, 'foxglove_msgs/' + f.type_name.rsplit('.', 1)[-1])
    elif f.type == _FDP.TYPE_ENUM:
        typ = 'uint8'
    elif f.type == _FDP.TYPE_BYTES:
        return 'uint8[]'
    else:
        typ = _SCALARS[f.type]
    return typ + ('[]' if f.label == _FDP.LABEL_REPEATED else '')


@functools.lru_cache(maxsize=1)
def msg_texts() -> dict[str, str]:
    """``.msg`` text of every ``foxglove_msgs`` type a ``SceneUpdate`` uses.

    Returns:
        ``{'foxglove_msgs/msg/X': text}``, dependencies before the types using them.
    """
    fds = descriptor_pb2.FileDescriptorSet.FromString(SceneUpdate.get_schema().data)
    out: dict[str, str] = {}
    for file in fds.file:                          # dependencies come first in the set
        if file.package != 'foxglove':
            continue
        for m in file.message_type:
            if '.foxglove.' + m.name in _MAPPED:
                continue
            lines = []
            for enum in m.enum_type:
                lines += [f'uint8 {v.name}={v.number}' for v in enum.value]
            lines += [f'{_field_type(f)} {f.name}' for f in m.field]
            out[f'foxglove_msgs/msg/{m.name}'] = '\n'.join(lines) + '\n'
    return out


def register() -> None:
    """Add the ``foxglove_msgs`` scene types to the recording typestore (idempotent)."""
    if SCENE_UPDATE in TYPESTORE.fielddefs:
        return
    for name, text in msg_texts().items():
        register_msg(name, text)
