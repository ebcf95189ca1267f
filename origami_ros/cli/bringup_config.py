"""What ``origami-bringup``'s runs share: configuration, checkpoint, the ROS side, the recording.

The ROS side (rclpy, the message types, rosbags) is imported on first use (:func:`ros`), so that
``origami-bringup --help`` and a bad argument answer at once instead of after ~4 s of imports.
"""
from __future__ import annotations

import functools
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import yaml

from origami_ros.control.design_file import read_checkpoint_design
from origami_ros.locate import config_dir, default_checkpoint
from origami_ros.node_support.parameter_schema import load_schema
from origami_ros.nodes import NODES, check_cross_node, params_by_node

__all__ = ['ros', 'load_yaml', 'node_parameters', 'bringup_settings', 'read_episode',
           'resolve_checkpoint', 'spin_until', 'run_parameters', 'finish_parameters',
           'destroy_nodes', 'stderr_log', 'configured_recorder_topics']


@functools.cache
def ros() -> SimpleNamespace:
    """The ROS side of the bringup, imported once: ``rclpy``, message types, executors."""
    import rclpy  # noqa: PLC0415
    from geometry_msgs.msg import PoseStamped  # noqa: PLC0415
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor  # noqa: PLC0415
    from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415
    from std_msgs.msg import String  # noqa: PLC0415

    from origami_ros.nodes.common import param_overrides  # noqa: PLC0415
    from origami_ros.nodes.policy_node import QOS_STATUS  # noqa: PLC0415
    return SimpleNamespace(rclpy=rclpy, PoseStamped=PoseStamped, String=String,
                           ExternalShutdownException=ExternalShutdownException,
                           SingleThreadedExecutor=SingleThreadedExecutor,
                           SignalHandlerOptions=SignalHandlerOptions,
                           param_overrides=param_overrides, QOS_STATUS=QOS_STATUS)


def stderr_log(text: str) -> None:
    """A progress line on stderr, ``[bringup] text``."""
    print(f'[bringup] {text}', file=sys.stderr, flush=True)


def load_yaml(name: str) -> dict:
    """``config/<name>.yaml`` as a dict: empty (with a warning) when missing or malformed."""
    try:
        p = config_dir() / f'{name}.yaml'
        if not p.is_file():
            return {}
        data = yaml.safe_load(p.read_text()) or {}
        return data if isinstance(data, dict) else {}
    except Exception as e:  # malformed YAML: warn, use defaults
        print(f'[WARN] [bringup]: config/{name}.yaml unreadable ({e}); using defaults',
              file=sys.stderr)
        return {}


def node_parameters(overrides: bool = True) -> dict[str, dict[str, Any]]:
    """``{node: {param: value}}`` from ``config/nodes.yaml`` and ``config/bringup.yaml``.

    ``ros__parameters`` under a ``/**`` wildcard, then under ``<node>``, ``/<node>`` or
    ``/**/<node>``; then, with ``overrides``, ``config/bringup.yaml``'s ``overrides``.

    Args:
        overrides: apply the demo overrides of ``config/bringup.yaml``.

    Returns:
        The parameters of every node of :data:`origami_ros.nodes.NODES`.
    """
    out = params_by_node(load_yaml('nodes'))
    if overrides:
        ov = bringup_settings().get('overrides') or {}
        for n in NODES:
            if isinstance(ov.get(n), dict):
                out[n].update(ov[n])
    return out


def bringup_settings() -> dict:
    """The ``bringup`` block of ``config/bringup.yaml`` (empty when missing or malformed)."""
    b = load_yaml('bringup').get('bringup') or {}
    return b if isinstance(b, dict) else {}


def read_episode(path: str | Path, namespace: str = '') -> dict:
    """Final tip (mm), collision flag and counts from a recording, via ``rosbags``.

    Args:
        path: the MCAP file.
        namespace: the arm's namespace (``arm1``, ``/arm1`` or empty).

    Returns:
        ``final_tip_mm`` (3 values or None), ``tip_count``, ``collided``, ``command_count``.
    """
    from rosbags.highlevel import AnyReader  # noqa: PLC0415 - not for --help

    tips: list[tuple] = []
    collided = False
    commands = 0
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    tip_t, coll_t, cmd_t = f'{ns}/tip_pose', f'{ns}/collision', f'{ns}/tendon_command'
    with AnyReader([Path(path)]) as r:
        conns = [c for c in r.connections if c.topic in (tip_t, coll_t, cmd_t)]
        for c, t, raw in r.messages(connections=conns):
            if c.topic == tip_t:
                m = r.deserialize(raw, c.msgtype)
                p = m.pose.position
                tips.append((t, p.x * 1e3, p.y * 1e3, p.z * 1e3))
            elif c.topic == coll_t:
                collided = collided or bool(r.deserialize(raw, c.msgtype).data)
            else:
                commands += 1
    return {'final_tip_mm': list(tips[-1][1:]) if tips else None, 'tip_count': len(tips),
            'collided': collided, 'command_count': commands}


def resolve_checkpoint(checkpoint: str | None, task: str,
                       design_name: str) -> tuple[str, dict, str]:
    """The checkpoint directory to run and its ``design.json``, or why there is none.

    Args:
        checkpoint: the directory given (``--checkpoint``), or None for the shipped
            ``checkpoints/<task>/<design_name>``.
        task: the task of the shipped checkpoint.
        design_name: its design (``coopt``, ``any_goal``, ...).

    Returns:
        ``(absolute directory, design, error)``: ``error`` is empty when the checkpoint was found
        and its design read, else a one-line reason (the run then exits with status 2).
    """
    if checkpoint is None:
        found = default_checkpoint(task, design_name)
        if found is None:
            return '', {}, (f'no shipped checkpoint found (checkpoints/{task}/{design_name}); '
                            f'give --checkpoint DIR')
        checkpoint = str(found)
    checkpoint = str(Path(checkpoint).expanduser().resolve())
    try:
        return checkpoint, read_checkpoint_design(checkpoint), ''
    except (OSError, ValueError) as e:
        return checkpoint, {}, str(e)


def spin_until(ex: object, pred: Callable[[], bool], deadline: float) -> bool:
    """Spin ``ex`` until ``pred()`` holds (True) or ``time.monotonic()`` passes ``deadline``."""
    while not pred():
        if time.monotonic() > deadline:
            return False
        ex.spin_once(timeout_sec=0.05)
    return True


def run_parameters(design: dict, checkpoint: str, heat_design: bool) -> dict[str, dict]:
    """The nodes' parameters for a run of ``checkpoint`` (``config/nodes.yaml``, the demo's).

    Args:
        design: the checkpoint's ``design.json``.
        checkpoint: its directory.
        heat_design: the scheduler heats the joints to the checkpoint's design at start-up
            (one episode); else it gets no start-up target (any goal: once per goal's plan).
    """
    n = int(design['n_modules'])
    params = node_parameters()
    params['sim_node'].update(n_modules=n, task=design['task'])
    params['stiffness_scheduler'].update(n_modules=n)
    params['stiffness_scheduler'].pop('target_stiffness', None)
    if heat_design:
        params['stiffness_scheduler']['design_file'] = checkpoint
    else:
        params['stiffness_scheduler'].pop('design_file', None)
    params['policy_node'].update(n_modules=n, checkpoint=checkpoint)
    return params


def configured_recorder_topics(params: dict) -> list[str]:
    """The recorder's topics: ``config/nodes.yaml``'s if it names them, else its schema's."""
    return list(params['episode_recorder'].get('topics')
                or load_schema('episode_recorder').defs['topics'].default)


def finish_parameters(params: dict, extra: dict | None, action_max_mm: float) -> str:
    """Merge the ``extra`` overrides (``{node: {name: value}}``); why the nodes disagree, or ''.

    (:func:`origami_ros.nodes.check_cross_node`: e.g. ``sim_node``'s ``max_command_step``
    below the policy's step limit.)
    """
    for k, v in (extra or {}).items():
        params.setdefault(k, {}).update(v)
    return check_cross_node(params, action_max_mm) or ''


def destroy_nodes(nodes: list, log: Callable[[str], None]) -> None:
    """Destroy the nodes, the last started first (the recorder finishes its file here)."""
    for nd in reversed(nodes):
        try:
            nd.destroy_node()
        except Exception as e:  # pragma: no cover
            log(f'destroying {nd.get_name()} failed: {e}')
