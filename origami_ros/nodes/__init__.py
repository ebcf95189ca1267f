"""ROS 2 nodes of origami_ros (thin glue over the pure logic in origami_ros.*).

``common`` holds what every node shares (schema-declared parameters, QoS, input validation,
``run_node``). :data:`NODES` is the one list of the package's nodes: ``setup.py`` (console
scripts), the launch file, ``origami-bringup``, the parameter tables of docs/ros.md and the tests
read it. A node ``x`` lives in ``origami_ros/nodes/x.py`` (class ``NODE_CLASSES[x]``, ``main()``)
with its parameters in ``config/params/x.yaml``. Importing this package imports no rclpy.

Where the nodes' parameters meet (``origami-bringup``, the launch file), :func:`params_by_node`
reads a ``--params-file`` mapping and :func:`check_cross_node` refuses a combination that
cannot work: ``sim_node``'s ``max_command_step`` (the arm's own step guard) below
``policy_node``'s step limit would make the arm refuse the policy's legitimate steps and stall
every episode.
"""
from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Any

from origami_ros.locate import load_config
from origami_ros.node_support.parameter_schema import load_schema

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

#: The other arm backends (``docs/arm_contract.md``) and the emulated devices: each stands in for
#: ``sim_node`` in the graph (``origami-bringup --backend``, the launch file's ``backend:=``).
BACKEND_NODE_CLASSES: dict[str, str] = {'mock_arm': 'MockArm', 'hardware_node': 'HardwareNode',
                                        'device_emulators': 'DeviceEmulators'}
BACKEND_NODES: tuple[str, ...] = tuple(BACKEND_NODE_CLASSES)

#: backend -> the node that is the arm (``emulated`` = ``hardware_node`` on ``device_emulators``)
BACKENDS: dict[str, str] = {'sim': 'sim_node', 'mock': 'mock_arm', 'emulated': 'hardware_node',
                            'hardware': 'hardware_node'}


def node_class(name: str) -> type:
    """The node class of ``name`` (imports the node module, hence rclpy).

    Args:
        name: a name of :data:`NODES`, :data:`OPTIONAL_NODES` or :data:`BACKEND_NODES`.

    Returns:
        The ``OrigamiNode`` subclass.
    """
    cls = NODE_CLASSES.get(name) or OPTIONAL_NODE_CLASSES.get(name) or \
        BACKEND_NODE_CLASSES[name]
    return getattr(importlib.import_module(f'origami_ros.nodes.{name}'), cls)


def params_by_node(cfg: Mapping, names: tuple[str, ...] = NODES) -> dict[str, dict[str, Any]]:
    """``{node: {param: value}}`` of a ``--params-file`` mapping (e.g. ``config/nodes.yaml``).

    ``ros__parameters`` under a ``/**`` (or ``**``) wildcard for every node, then under
    ``<node>``, ``/<node>`` or ``/**/<node>``; anything else is ignored.

    Args:
        cfg: the parsed YAML (a non-mapping counts as empty).
        names: the nodes to collect.

    Returns:
        The parameters of each of ``names`` (empty where the file sets none).
    """
    out: dict[str, dict[str, Any]] = {n: {} for n in names}
    if not isinstance(cfg, Mapping):
        return out

    def section(key: str) -> Mapping:
        entry = cfg.get(key)
        rp = entry.get('ros__parameters') if isinstance(entry, Mapping) else None
        return rp if isinstance(rp, Mapping) else {}
    for key in ('/**', '**'):
        for n in names:
            out[n].update(section(key))
    for n in names:
        out[n].update(section(n) or section('/' + n) or section('/**/' + n))
    return out


def check_cross_node(params: Mapping[str, Mapping[str, Any]],
                     action_max_mm: float | None = None) -> str:
    """Why these nodes' parameters cannot work together, or ``''`` when they can.

    ``sim_node``'s ``max_command_step`` (m; 0: no guard) must be at least ``policy_node``'s
    step limit: its ``step_limit`` (m), or when that is 0 the task's ``action_max_mm``. Every
    command the policy node sends lies within its step limit of the arm's applied command (the
    re-synchronisation rule, :mod:`origami_ros.control.resync`); a tighter guard in the arm refuses
    such commands, and the policy then waits for ever for the arm to apply them. Missing
    parameters take the nodes' defaults (``config/params/<node>.yaml``).

    Args:
        params: ``{node: {param: value}}`` as the nodes will get them.
        action_max_mm: the task's ``action_max_mm`` (the checkpoint's task); None: that of
            ``config/tasks.yaml`` (its ``env`` settings, which every task uses).

    Returns:
        A one-line reason naming both parameters and the fix, or ``''``.
    """
    try:
        sim = load_schema('sim_node').typed(params.get('sim_node') or {})
        pol = load_schema('policy_node').typed(params.get('policy_node') or {})
    except (ValueError, TypeError):    # a malformed value: the node itself refuses it, clearly
        return ''
    if action_max_mm is None:
        action_max_mm = float(load_config('tasks')['env']['action_max_mm'])
    guard = float(sim.max_command_step)
    action_m = float(action_max_mm) * 1e-3
    if 0 < pol.step_limit < action_m:
        step, source = float(pol.step_limit), f'policy_node step_limit = {pol.step_limit:g} m'
    else:      # the step limit in effect is at most a full action
        step = action_m
        source = (f"policy_node step_limit = {pol.step_limit:g} m, in effect the task's "
                  f"action_max {step:g} m")
    if guard <= 0 or guard >= step - 1e-9:
        return ''
    return (f'sim_node max_command_step = {guard:g} m is below the step limit of the policy '
            f'({source}): the arm would refuse the policy\'s steps and stall every episode; set '
            f'max_command_step to at least {step:g} m (config/nodes.yaml), or 0 for no guard')
