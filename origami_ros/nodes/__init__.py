"""ROS 2 nodes of origami_ros (thin glue over the pure logic in origami_ros.*).

``common`` holds what every node shares (schema-declared parameters, QoS, input validation,
``run_node``). :data:`NODES` is the one list of the package's nodes: ``setup.py`` (console
scripts), the launch file, ``origami-bringup``, the README's parameter tables and the tests read
it. A node ``x`` lives in ``origami_ros/nodes/x.py`` (class ``NODE_CLASSES[x]``, ``main()``)
with its parameters in ``config/params/x.yaml``. Importing this package imports no rclpy.
"""
from __future__ import annotations

import importlib

#: node name -> class name in ``origami_ros.nodes.<node name>``, in start-up order.
NODE_CLASSES: dict[str, str] = {
    'sim_node': 'SimNode',
    'stiffness_scheduler': 'StiffnessScheduler',
    'policy_node': 'PolicyNode',
    'episode_recorder': 'EpisodeRecorder',
}

#: The package's nodes (executables of the same names), in start-up order.
NODES: tuple[str, ...] = tuple(NODE_CLASSES)

#: Nodes started only on request (``origami-bringup --live``), not part of :data:`NODES`' graph.
OPTIONAL_NODE_CLASSES: dict[str, str] = {'live_view': 'LiveView'}

#: Their names (executables of the same names).
OPTIONAL_NODES: tuple[str, ...] = tuple(OPTIONAL_NODE_CLASSES)


def node_class(name: str) -> type:
    """The node class of ``name`` (imports the node module, hence rclpy).

    Args:
        name: a name of :data:`NODES` or :data:`OPTIONAL_NODES`.

    Returns:
        The ``OrigamiNode`` subclass.
    """
    cls = NODE_CLASSES.get(name) or OPTIONAL_NODE_CLASSES[name]
    return getattr(importlib.import_module(f'origami_ros.nodes.{name}'), cls)
