"""MCAP episode files in the ROS 2 profile (``docs/spec/ros.md``, *episode_recorder*).

Shared by the ``episode_recorder`` node, the bringup and offline tools. A file written here is
what ``ros2 bag record -s mcap`` writes for the same topics: profile ``ros2``, one ``ros2msg``
schema per message type (the definition ``rosbags``' Kilted typestore generates, see
:mod:`origami_ros.recording.msgdefs`), one ``cdr`` channel per topic carrying rosbag2's
``offered_qos_profiles`` and ``topic_type_hash`` (RIHS01) metadata, the ``rosbag2`` metadata
record (``ROS_DISTRO``), zstd-compressed chunks, and a summary section with message indexes and
statistics: what ``rosbag2_storage_mcap`` writes, so ``ros2 bag info`` shows every field.
Foxglove, ``mcap info`` and the ``rosbags`` library read it.

Crash safety: the file is written as ``<path>.partial`` and renamed to ``<path>`` by
:meth:`EpisodeWriter.close` after the summary is written, so a complete ``.mcap`` is always a
finished file. A chunk is closed and flushed to the OS when it reaches ``chunk_size`` bytes or
``flush_period`` seconds after its first message, so a process that dies without closing (power
loss, SIGKILL) loses at most the chunk in progress: :func:`recover` rebuilds a finished file from
the complete chunks of a ``.partial`` file. SIGINT/SIGTERM in the nodes close the file properly.

Messages may be given as already-serialized CDR ``bytes`` (what a ``raw=True`` subscription
delivers), as rclpy message objects or as plain dicts (both encoded with ``rosbags``'
typestore, :func:`origami_ros.recording.msgdefs.serialize`).
"""
from __future__ import annotations

import os
import threading
import time
from pathlib import Path
from typing import Any

from mcap import __version__ as _MCAP_VERSION
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from .msgdefs import message_definition, normalize_type, serialize, type_hash

__all__ = ['EpisodeWriter', 'recover', 'qos_metadata', 'read_counts', 'read_metadata',
           'PARTIAL_SUFFIX', 'ROS_DISTRO']

PARTIAL_SUFFIX = '.partial'

# The distribution of the message definitions (rosbags' typestore and the PyPI wheels): what
# rosbag2 writes in its "rosbag2" metadata record; a sourced ROS install's own value wins.
ROS_DISTRO = os.environ.get('ROS_DISTRO') or 'kilted'

# rmw's "infinite" duration as rosbag2 writes it in offered_qos_profiles
_INF = {'sec': 9223372036, 'nsec': 854775807}

_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE, '': CompressionType.NONE}


def qos_metadata(qos: Any = None) -> str:
    """rosbag2's ``offered_qos_profiles`` YAML for the publishers of one topic.

    Args:
        qos: an ``rclpy.qos.QoSProfile``, ``'latched'`` (reliable, transient local, depth 1),
            ``None`` (reliable, volatile, keep last 10), or a list of those (several publishers).

    Returns:
        The YAML text.
    """
    items = qos if isinstance(qos, (list, tuple)) else [qos]
    out = []
    for q in items:
        hist, depth, rel, dur = 'keep_last', 10, 'reliable', 'volatile'
        if q == 'latched':
            depth, dur = 1, 'transient_local'
        elif q is not None:
            hist = _enum_name(q.history, 'keep_last')
            depth = int(getattr(q, 'depth', 10) or 0)
            rel = _enum_name(q.reliability, 'reliable')
            dur = _enum_name(q.durability, 'volatile')
        out.append(
            f'- history: {hist}\n  depth: {depth}\n  reliability: {rel}\n'
            f'  durability: {dur}\n  deadline:\n    sec: {_INF["sec"]}\n    nsec: {_INF["nsec"]}\n'
            f'  lifespan:\n    sec: {_INF["sec"]}\n    nsec: {_INF["nsec"]}\n'
            f'  liveliness: automatic\n  liveliness_lease_duration:\n'
            f'    sec: {_INF["sec"]}\n    nsec: {_INF["nsec"]}\n'
            f'  avoid_ros_namespace_conventions: false')
    return '\n'.join(out)


def _enum_name(v: Any, default: str) -> str:
    name = getattr(v, 'name', None)
    return name.lower() if isinstance(name, str) else default


class EpisodeWriter:
    """One MCAP file in the ROS 2 profile.

    Thread-safe (one lock). ``write`` after ``close`` raises ``ValueError``.

    Args:
        path: final file name (``.mcap``); written as ``path + '.partial'`` until closed.
        topics: ``{topic: 'pkg/msg/Type'}`` registered up front (more with :meth:`add_topic`).
        qos: ``{topic: QoSProfile | 'latched' | None}`` for the channel metadata.
        chunk_size: close a chunk after about this many (uncompressed) bytes.
        flush_period: close and flush a chunk at the latest this many seconds after its first
            message (0: only by size).
        compression: ``'zstd'`` (rosbag2's default), ``'lz4'`` or ``'none'``.
        metadata: ``{name: {key: value}}`` metadata records written at the start (besides the
            ``rosbag2`` record).

    Raises:
        ValueError: unknown compression.
        OSError: the file cannot be created.
    """

    def __init__(self, path: str | Path, topics: dict[str, str] | None = None, *,
                 qos: dict[str, Any] | None = None, chunk_size: int = 256 * 1024,
                 flush_period: float = 1.0, compression: str = 'zstd',
                 metadata: dict[str, dict[str, str]] | None = None):
        self.path = Path(path)
        self.partial_path = self.path.with_name(self.path.name + PARTIAL_SUFFIX)
        comp = _COMPRESSION.get(compression)
        if comp is None:
            raise ValueError(f'compression must be zstd, lz4 or none, got {compression!r}')
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_period = float(flush_period)
        self._lock = threading.RLock()
        self._stream = open(self.partial_path, 'wb')
        try:
            self._writer = Writer(self._stream, chunk_size=int(chunk_size), compression=comp)
            self._writer.start(profile='ros2',
                               library=f'python mcap {_MCAP_VERSION}; origami_ros')
        except Exception:
            self._stream.close()
            raise
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self.counts: dict[str, int] = {}
        self.first_ns: int | None = None
        self.last_ns: int | None = None
        self._chunk_t0: float | None = None
        self._pos = self._stream.tell()
        self._closed = False
        self._writer.add_metadata('rosbag2', {'ROS_DISTRO': ROS_DISTRO})
        for name, data in (metadata or {}).items():
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        for topic, typ in (topics or {}).items():
            self.add_topic(topic, typ, (qos or {}).get(topic))
        self._stream.flush()

    # -- registration --------------------------------------------------------------------
    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return sum(self.counts.values())

    def topics(self) -> dict[str, str]:
        """The registered channels.

        Returns:
            ``{topic: 'pkg/msg/Type'}``.
        """
        return {t: typ for t, (_, typ) in self._channels.items()}

    def add_topic(self, topic: str, type_name: str, qos: Any = None) -> None:
        """Register a channel for ``topic`` (no-op if it exists with the same type).

        Args:
            topic: topic name.
            type_name: message type.
            qos: see :func:`qos_metadata`.

        Raises:
            ValueError: the topic exists with another type, or the type is unknown.
        """
        full = normalize_type(type_name)
        with self._lock:
            self._check_open()
            if topic in self._channels:
                if self._channels[topic][1] != full:
                    raise ValueError(f'topic {topic} already recorded with type '
                                     f'{self._channels[topic][1]}, not {full}')
                return
            sid = self._schemas.get(full)
            if sid is None:
                sid = self._writer.register_schema(full, 'ros2msg',
                                                   message_definition(full).encode())
                self._schemas[full] = sid
            cid = self._writer.register_channel(
                topic=topic, message_encoding='cdr', schema_id=sid,
                metadata={'offered_qos_profiles': qos_metadata(qos),
                          'topic_type_hash': type_hash(full)})
            self._channels[topic] = (cid, full)
            self.counts.setdefault(topic, 0)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a metadata record now (readers find it through the summary's index).

        Args:
            name: record name.
            data: ``{key: value}`` (values converted to ``str``).

        Raises:
            ValueError: the file is closed.
        """
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    # -- writing -------------------------------------------------------------------------
    def write(self, topic: str, msg: Any, stamp_ns: int | None = None,
              publish_ns: int | None = None, type_name: str | None = None) -> None:
        """Append one message.

        Args:
            topic: topic; an unregistered one is registered with ``type_name`` or, for an rclpy
                message, the message's own type.
            msg: CDR ``bytes``, an rclpy message or a ``dict``.
            stamp_ns: log (receive) time, ns since the epoch (default: now).
            publish_ns: publish time (default: ``stamp_ns``).
            type_name: type of an unregistered topic.

        Raises:
            KeyError: unregistered topic and no type.
            TypeError: an rclpy message of another type than the channel's.
            ValueError: the file is closed.
        """
        with self._lock:
            self._check_open()
            if topic not in self._channels:
                if type_name is None:
                    type_name = _rclpy_type_name(msg)
                if type_name is None:
                    raise KeyError(f'topic {topic} is not registered (give type_name)')
                self.add_topic(topic, type_name)
            cid, full = self._channels[topic]
            data = self._serialize(full, msg)
            t = time.time_ns() if stamp_ns is None else int(stamp_ns)
            p = t if publish_ns is None else int(publish_ns)
            seq = self.counts[topic]
            self._writer.add_message(channel_id=cid, log_time=t, data=data, publish_time=p,
                                     sequence=seq & 0xFFFFFFFF)
            self.counts[topic] = seq + 1
            self.first_ns = t if self.first_ns is None else min(self.first_ns, t)
            self.last_ns = t if self.last_ns is None else max(self.last_ns, t)
            self._after_write()

    @staticmethod
    def _serialize(full: str, msg: Any) -> bytes:
        if isinstance(msg, (bytes, bytearray, memoryview)):
            return bytes(msg)
        # Not rclpy.serialization.serialize_message: with the Kilted PyPI wheels it returns a
        # buffer longer than the CDR data, padded with uninitialised bytes, which strict readers
        # such as rosbags refuse as "CDR message size mismatch".
        have = _rclpy_type_name(msg)
        if have is not None and have != full:
            raise TypeError(f'message of type {have} written to a {full} channel')
        return serialize(full, msg)

    def _after_write(self) -> None:
        now = time.monotonic()
        pos = self._stream.tell()
        if pos != self._pos:                      # the writer closed a chunk: push it out
            self._stream.flush()
            self._pos = pos
            self._chunk_t0 = now
            return
        if self._chunk_t0 is None:
            self._chunk_t0 = now
        elif self.flush_period > 0 and now - self._chunk_t0 >= self.flush_period:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS."""
        with self._lock:
            if self._closed:
                return
            self._writer.flush()
            self._stream.flush()
            self._pos = self._stream.tell()
            self._chunk_t0 = None

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f'{self.path} is closed')

    # -- closing -------------------------------------------------------------------------
    def close(self) -> Path:
        """Write the summary, fsync and rename ``.partial`` to the final name (idempotent).

        Returns:
            The final path.
        """
        with self._lock:
            if self._closed:
                return self.path
            self._closed = True
            try:
                self._writer.finish()
                self._stream.flush()
                try:
                    os.fsync(self._stream.fileno())
                except OSError:  # pragma: no cover - e.g. a pipe
                    pass
            finally:
                self._stream.close()
            os.replace(self.partial_path, self.path)
            return self.path

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort
        try:
            if not self._closed:
                self.close()
        except Exception:
            pass


def _rclpy_type_name(msg: Any) -> str | None:
    if not hasattr(msg, 'get_fields_and_field_types'):
        return None
    cls = type(msg)
    parts = getattr(cls, '__module__', '').split('.')      # 'std_msgs.msg._bool'
    if len(parts) >= 2 and parts[1] == 'msg':
        return f'{parts[0]}/msg/{cls.__name__}'
    return None


def recover(partial: str | Path, out: str | Path | None = None) -> tuple[Path, int]:
    """Rebuild a finished MCAP from an unfinished one (no summary, maybe a torn last record).

    Every complete chunk's messages and every metadata record are kept; the torn tail is
    dropped.

    Args:
        partial: the ``.partial`` file.
        out: output path (default: the name without ``.partial``, or
            ``<name>.recovered.mcap``).

    Returns:
        ``(path of the recovered file, number of messages kept)``.
    """
    partial = Path(partial)
    if out is None:
        name = partial.name
        out = partial.with_name(name[:-len(PARTIAL_SUFFIX)] if name.endswith(PARTIAL_SUFFIX)
                                else partial.stem + '.recovered.mcap')
    out = Path(out)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: list[Metadata] = []
    messages = []
    with open(partial, 'rb') as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=False)
        try:
            for rec in reader.records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Metadata):
                    metadata.append(rec)
                elif isinstance(rec, Message):
                    messages.append(rec)
        except Exception:  # torn tail: end of the usable data
            pass
    tmp = out.with_name(out.name + '.tmp')
    with open(tmp, 'wb') as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile='ros2', library='origami_ros recover')
        for m in metadata:
            w.add_metadata(m.name, dict(m.metadata))
        sid_map, cid_map = {}, {}
        for sid, s in schemas.items():
            sid_map[sid] = w.register_schema(s.name, s.encoding, s.data)
        for cid, c in channels.items():
            if c.schema_id in sid_map:
                cid_map[cid] = w.register_channel(c.topic, c.message_encoding,
                                                  sid_map[c.schema_id], dict(c.metadata))
        kept = 0
        for m in messages:
            if m.channel_id in cid_map:
                w.add_message(cid_map[m.channel_id], m.log_time, m.data, m.publish_time,
                              m.sequence)
                kept += 1
        w.finish()
    os.replace(tmp, out)
    return out, kept


def read_counts(path: str | Path) -> dict[str, int]:
    """Message counts of a finished MCAP file (from its summary).

    Args:
        path: the file.

    Returns:
        ``{topic: message count}``.
    """
    with open(path, 'rb') as f:
        summ = make_reader(f).get_summary()
    if summ is None or summ.statistics is None:
        return {}
    return {summ.channels[cid].topic: n
            for cid, n in summ.statistics.channel_message_counts.items()}


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata records of an MCAP file.

    Args:
        path: the file.

    Returns:
        ``{record name: {key: value}}``.
    """
    with open(path, 'rb') as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
