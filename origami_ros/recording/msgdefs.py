"""Message types for MCAP recordings, from ``rosbags``' typestore (ROS 2 Kilted).

An MCAP file in the ROS 2 profile stores, per channel, a ``ros2msg`` schema (the type's
definition followed by every type it uses, each after a line of 80 ``=`` and ``MSG: pkg/Type``)
and, per channel, the type's RIHS01 hash (``topic_type_hash``). Both come from ``rosbags``'
typestore for ROS 2 Kilted (:func:`message_definition` is ``generate_msgdef(..., ros_version=2)``,
:func:`type_hash` is ``hash_rihs01``), which holds every standard message package; no ament
index, no ``.msg`` files are needed. A type outside the store (a custom package) can be added
with :func:`register_msg`.

:func:`to_rosbags` turns an rclpy message object or a plain ``dict`` into the typestore's message
object, which :func:`serialize` encodes as CDR.
"""
from __future__ import annotations

import functools
import importlib
import re
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.base import Nodetype

__all__ = ['TYPESTORE', 'normalize_type', 'message_definition', 'type_hash', 'import_message',
           'register_msg', 'to_rosbags', 'serialize', 'deserialize']

TYPESTORE = get_typestore(Stores.ROS2_KILTED)

_DTYPES = {'bool': np.bool_, 'byte': np.uint8, 'char': np.uint8, 'uint8': np.uint8,
           'int8': np.int8, 'int16': np.int16, 'uint16': np.uint16, 'int32': np.int32,
           'uint32': np.uint32, 'int64': np.int64, 'uint64': np.uint64, 'float32': np.float32,
           'float64': np.float64}


def normalize_type(name: str) -> str:
    """The full name ``pkg/msg/Type`` of a message type.

    Args:
        name: ``pkg/msg/Type`` or ``pkg/Type``.

    Returns:
        ``pkg/msg/Type``.

    Raises:
        ValueError: ``name`` is not a message type name.
    """
    parts = [p for p in str(name).strip().strip('/').split('/') if p]
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] != 'msg' or not all(re.match(r'^[A-Za-z_]\w*$', p)
                                                       for p in parts):
        raise ValueError(f'bad message type {name!r}: expected pkg/msg/Type')
    return '/'.join(parts)


def _known(name: str) -> str:
    full = normalize_type(name)
    if full not in TYPESTORE.fielddefs:
        raise ValueError(f'message type {full} is not in the ROS 2 Kilted typestore of rosbags '
                         f'(register its .msg text with register_msg)')
    return full


@functools.cache
def message_definition(name: str) -> str:
    """The ``ros2msg`` schema text of a type (its definition and every type it uses).

    Args:
        name: message type, ``pkg/msg/Type`` or ``pkg/Type``.

    Returns:
        The text ``rosbags`` generates with ``generate_msgdef(name, ros_version=2)``.

    Raises:
        ValueError: unknown type.
    """
    return TYPESTORE.generate_msgdef(_known(name), ros_version=2)[0]


@functools.cache
def type_hash(name: str) -> str:
    """The type's RIHS01 hash (``RIHS01_<sha256 hex>``), as rosidl and rosbag2 write it.

    Args:
        name: message type.

    Returns:
        The hash string.

    Raises:
        ValueError: unknown type.
    """
    return TYPESTORE.hash_rihs01(_known(name))


def register_msg(name: str, text: str) -> None:
    """Add a message type (and the types its ``.msg`` text defines) to the typestore.

    Args:
        name: ``pkg/msg/Type``.
        text: ``.msg`` text, optionally followed by ``MSG:`` sections of its dependencies.
    """
    full = normalize_type(name)
    if full not in TYPESTORE.fielddefs:
        TYPESTORE.register(get_types_from_msg(text, full))
        message_definition.cache_clear()
        type_hash.cache_clear()


def import_message(name: str) -> type:
    """The generated rclpy Python class of a message type.

    Args:
        name: message type.

    Returns:
        The class (e.g. ``std_msgs.msg.Bool``).

    Raises:
        ValueError: the message package is not installed.
    """
    pkg, sub, typ = normalize_type(name).split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.{sub}'), typ)
    except (ImportError, AttributeError):
        raise ValueError(f'message type {name!r} not found (is the {pkg} message package '
                         f'installed?)') from None


def _field(value: Any, key: str) -> Any:
    if isinstance(value, dict):
        return value.get(key)
    return getattr(value, key, None)


def _convert(node: tuple, value: Any) -> Any:
    kind, detail = node
    if kind == Nodetype.NAME:
        return to_rosbags(detail, value)
    if kind == Nodetype.BASE:
        base = detail[0]
        if value is None:
            return '' if base in ('string', 'wstring') else _DTYPES[base](0).item()
        if base in ('string', 'wstring'):
            return str(value)
        return _DTYPES[base](value).item()
    # ARRAY / SEQUENCE: ((element node), length)
    elem, length = detail
    items = [] if value is None else value
    if elem[0] == Nodetype.BASE and elem[1][0] not in ('string', 'wstring'):
        if isinstance(items, (bytes, bytearray, memoryview)):
            arr = np.frombuffer(bytes(items), dtype=np.uint8)
        else:
            arr = np.asarray(items, dtype=_DTYPES[elem[1][0]]).reshape(-1)
        if kind == Nodetype.ARRAY and value is None:
            arr = np.zeros(length, dtype=_DTYPES[elem[1][0]])
        return arr
    out = [_convert(elem, v) for v in items]
    if kind == Nodetype.ARRAY and value is None:
        out = [_convert(elem, None) for _ in range(length)]
    return out


def to_rosbags(name: str, value: Any) -> Any:
    """A message as the typestore's message object (what :func:`serialize` encodes).

    Args:
        name: message type.
        value: an rclpy message, a ``dict`` (nested dicts / lists / numbers), or already a
            typestore object; missing fields take their zero value.

    Returns:
        The typestore's message instance.

    Raises:
        ValueError: unknown type.
    """
    full = _known(name)
    cls = TYPESTORE.types[full]
    if isinstance(value, cls):
        return value
    _, fields = TYPESTORE.fielddefs[full]
    return cls(**{f: _convert(node, None if value is None else _field(value, f))
                  for f, node in fields})


def serialize(name: str, value: Any) -> bytes:
    """CDR bytes of a message.

    Args:
        name: message type.
        value: see :func:`to_rosbags`.

    Returns:
        The CDR (little-endian) encoding.
    """
    full = _known(name)
    return bytes(TYPESTORE.serialize_cdr(to_rosbags(full, value), full))


def deserialize(name: str, data: bytes) -> Any:
    """The typestore's message object from CDR bytes.

    Args:
        name: message type.
        data: CDR bytes.

    Returns:
        The decoded message.
    """
    return TYPESTORE.deserialize_cdr(data, _known(name))
