"""How the episode recorder subscribes a topic: its type and QoS from the ROS graph (pure).

Like ``ros2 bag record`` (``docs/episode_recorder.md``): the type the publishers advertise
(else that of another node's subscription), and a QoS that is reliable unless a publisher is
best-effort, transient-local when every publisher is, with a history of at least
:data:`RECORD_DEPTH`. The arguments are the endpoint infos rclpy returns
(``get_publishers_info_by_topic``), read by attribute only.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

# History depth of every recording subscription (at least; more if a publisher offers more):
# 100 messages = 2 s at the sim's 50 Hz, so a stall of the recorder itself (a scene encoded, a
# file rolled over, a loaded machine) queues messages instead of dropping them, where the
# topics' default depth of 10 would lose any stall longer than 0.2 s.
RECORD_DEPTH = 100


def graph_type(publishers: Sequence[Any], subscribers: Sequence[Any],
               me: tuple[str, str]) -> tuple[str | None, str]:
    """The topic's type in the graph, or None and why not.

    The publishers' type, else that of another node's subscription (subscribing before the
    first publisher appears catches its first message: the sim subscribes tendon_command long
    before the policy's first command). The recorder's own subscriptions (``me``: its name and
    namespace) do not count, so they are not recorded without a publisher.

    Args:
        publishers: the topic's publisher infos.
        subscribers: its subscription infos.
        me: ``(node name, namespace)`` of the recorder.

    Returns:
        ``(type, '')``, or ``(None, 'no publisher yet')`` / ``(None, 'several types [...]')``.
    """
    infos = list(publishers)
    if not infos:
        infos = [i for i in subscribers if (i.node_name, i.node_namespace) != tuple(me)]
    types = sorted({i.topic_type for i in infos})
    if not types:
        return None, 'no publisher yet'
    if len(types) > 1:
        return None, f'several types {types}'
    return types[0], ''


def recording_qos(publishers: Sequence[Any], best_effort: Any,
                  transient_local: Any) -> tuple[bool, bool, int] | None:
    """The subscription's ``(best effort, transient local, depth)``; None without publishers.

    Args:
        publishers: the topic's publisher infos (``qos_profile``).
        best_effort: the value of ``ReliabilityPolicy.BEST_EFFORT``.
        transient_local: the value of ``DurabilityPolicy.TRANSIENT_LOCAL``.
    """
    if not publishers:
        return None
    be = any(i.qos_profile.reliability == best_effort for i in publishers)
    tl = all(i.qos_profile.durability == transient_local for i in publishers)
    depth = max(RECORD_DEPTH, max(int(i.qos_profile.depth or 0) for i in publishers))
    return be, tl, depth
