"""``origami-topic-echo``: ``ros2 topic echo`` for machines without the ``ros2`` command.

    origami-topic-echo /tip_pose                       # print every message, YAML, '---' between
    origami-topic-echo /tip_pose --count 3             # exit after 3 messages
    origami-topic-echo /stiffness_ready --once         # = --count 1
    origami-topic-echo /x --type std_msgs/msg/Float64MultiArray   # don't wait for discovery

Without ``--type`` the message type is discovered from the ROS graph
(``get_topic_names_and_types``), waiting up to ``--timeout`` seconds for a publisher. The
subscription's QoS follows the publishers like ``ros2 topic echo`` does: reliable unless a
publisher is best-effort, transient-local when every publisher is (so latched topics such as
``/stiffness_ready`` deliver their last value). Exit status: 0 after ``--count`` messages or
Ctrl-C, 1 if the topic or its first message does not show up within ``--timeout``, 2 on a usage
error (unknown type, topic with several types).
"""
from __future__ import annotations

import argparse
import array
import sys
import time
from typing import Any

import numpy as np
import rclpy
import rclpy.node
import yaml
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args

from origami_ros.recording.msgdefs import import_message


def to_plain(msg: Any) -> Any:
    """A message as nested dicts / lists / numbers (field order kept).

    Args:
        msg: an rclpy message (or a field value of one).

    Returns:
        The plain value.
    """
    if hasattr(msg, 'get_fields_and_field_types'):
        return {f: to_plain(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, (list, tuple, array.array, np.ndarray)):
        return [to_plain(v) for v in msg]
    if isinstance(msg, np.generic):
        return msg.item()
    if isinstance(msg, bytes):
        return list(msg)
    return msg


def format_message(msg: Any) -> str:
    """One message as ``ros2 topic echo`` prints it.

    ``ros2 topic echo`` (``rosidl_runtime_py.message_to_yaml``) dumps the message's fields in
    order with PyYAML, block style, no line wrapping; the same dump is used here.

    Args:
        msg: an rclpy message.

    Returns:
        The YAML text followed by the ``---`` separator line.
    """
    text = yaml.safe_dump(to_plain(msg), sort_keys=False, default_flow_style=False,
                          allow_unicode=True, width=sys.maxsize)
    return text + '---'


def _qos_for(node: rclpy.node.Node, topic: str) -> QoSProfile:
    qos = QoSProfile(depth=10)
    qos.reliability = ReliabilityPolicy.RELIABLE
    qos.durability = DurabilityPolicy.VOLATILE
    try:
        infos = node.get_publishers_info_by_topic(topic)
    except Exception:  # pragma: no cover
        infos = []
    if infos:
        if any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos):
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        if all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos):
            qos.durability = DurabilityPolicy.TRANSIENT_LOCAL
    return qos


def _message_class(node: object, topic: str, args: argparse.Namespace) -> tuple[type | None, int]:
    """The topic's message class (``--type`` or discovered), or ``(None, exit status)``."""
    start = time.monotonic()
    disc_timeout = args.timeout if args.timeout is not None else 10.0
    if args.msg_type:
        try:
            msg_cls = import_message(args.msg_type)
        except ValueError as e:
            print(f'error: {e}', file=sys.stderr)
            return None, 2
        # give discovery a moment so the QoS can follow the publishers
        t_end = time.monotonic() + min(1.0, disc_timeout)
        while time.monotonic() < t_end and not node.count_publishers(topic):
            rclpy.spin_once(node, timeout_sec=0.05)
        return msg_cls, 0
    types: list[str] = []
    while True:
        types = dict(node.get_topic_names_and_types()).get(topic, [])
        if types or time.monotonic() - start > disc_timeout:
            break
        rclpy.spin_once(node, timeout_sec=0.1)
    if not types:
        print(f'error: topic {topic} not found within {disc_timeout:g} s (give --type '
              f'to subscribe before it appears)', file=sys.stderr)
        return None, 1
    if len(types) > 1:
        print(f'error: topic {topic} has several types {types}; choose one with --type',
              file=sys.stderr)
        return None, 2
    try:
        return import_message(types[0]), 0
    except ValueError as e:
        print(f'error: {e}', file=sys.stderr)
        return None, 2


def main(argv: list[str] | None = None) -> int:
    """Run ``origami-topic-echo`` (see the module docstring).

    Args:
        argv: command line without the program name (default ``sys.argv[1:]``).

    Returns:
        The exit status.
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(
        prog='origami-topic-echo',
        description='Print the messages of a ROS 2 topic (like `ros2 topic echo`).')
    ap.add_argument('topic', help='topic name, e.g. /tip_pose')
    ap.add_argument('--type', dest='msg_type', default=None,
                    help='message type pkg/msg/Name (default: discovered from the graph)')
    ap.add_argument('--count', '-n', type=int, default=0,
                    help='exit after N messages (default: run until Ctrl-C)')
    ap.add_argument('--once', action='store_true', help='same as --count 1')
    ap.add_argument('--timeout', type=float, default=None,
                    help='give up (exit 1) if the topic or a message does not show up within this '
                         'many seconds (default: 10 s for discovery, then no limit)')
    args = ap.parse_args(remove_ros_args(['x'] + argv)[1:])
    count = 1 if args.once else args.count
    if count < 0:
        ap.error('--count must be >= 0')
    topic = args.topic if args.topic.startswith('/') else '/' + args.topic

    rclpy.init(args=['origami-topic-echo'] + argv)
    node = rclpy.create_node(f'origami_topic_echo_{int(time.time() * 1e3) % 10**9}')
    status = 0
    try:
        msg_cls, status = _message_class(node, topic, args)
        if msg_cls is None:
            return status
        received = [0]

        def on_msg(msg: object) -> None:
            received[0] += 1
            print(format_message(msg), flush=True)

        node.create_subscription(msg_cls, topic, on_msg, _qos_for(node, topic))
        t0 = time.monotonic()
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=0.1)
            if count and received[0] >= count:
                break
            if args.timeout is not None and received[0] == 0 \
                    and time.monotonic() - t0 > args.timeout:
                print(f'error: no message on {topic} within {args.timeout:g} s', file=sys.stderr)
                status = 1
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BrokenPipeError:  # `| head`
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    raise SystemExit(main())
