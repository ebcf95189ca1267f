"""Launch the origami_ros nodes on a full ROS 2 install (after ``colcon build``).

    ros2 launch origami_ros origami_bringup.launch.py
    ros2 launch origami_ros origami_bringup.launch.py checkpoint:=/path/to/ckpt demo:=false
    ros2 launch origami_ros origami_bringup.launch.py namespace:=arm1   # /arm1/tip_pose, ...

Starts ``sim_node``, ``stiffness_scheduler``, ``policy_node`` and ``episode_recorder`` as separate
processes with the parameters of ``config/nodes.yaml`` (``params_file``), the checkpoint's task
for the simulator, the checkpoint's design for the scheduler, and, with ``demo:=true`` (default),
the demo overrides of ``config/bringup.yaml`` (fast 0.1 s heater lag). The recorder writes one
MCAP file per episode to ``output_dir`` and finishes it when the policy publishes
``/episode_done``; the nodes keep running until Ctrl-C (``origami-bringup`` is the one-shot,
single-process equivalent that also reports the result).

``namespace`` puts all four nodes, and every topic and service they use, under one namespace
(the nodes use relative names), so two arms can share a domain. ``ros2 launch`` forwards one
Ctrl-C to the nodes as SIGINT and the terminal sends another: the nodes exit 0 on either.

The nodes' parameters meet here, so the launch refuses (``RuntimeError``, which ``ros2 launch``
prints as the reason and exits 1) a combination that cannot work: ``sim_node``'s
``max_command_step`` below the policy's step limit
(:func:`origami_ros.nodes.check_cross_node`).

Wheel-only machines have no ``launch``; its modules are imported inside
:func:`generate_launch_description`, so this file can be imported and checked anywhere.
"""
from __future__ import annotations

import json
import os
from typing import TYPE_CHECKING, Any

import yaml

from origami_ros.nodes import NODES, check_cross_node, params_by_node

if TYPE_CHECKING:   # ``launch`` exists only on a full ROS 2 install (module docstring)
    from launch import LaunchContext, LaunchDescription

PACKAGE = 'origami_ros'


def _share_dir() -> str:
    try:
        from ament_index_python.packages import (  # noqa: PLC0415 - optional: full install only
            get_package_share_directory,
        )
        return get_package_share_directory(PACKAGE)
    except Exception:  # source tree / no ament index: the repository next to this file
        return os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _default_checkpoint(share: str) -> str:
    for base in (os.environ.get('ORIGAMI_ROS_CHECKPOINTS_DIR', ''),
                 os.path.join(share, 'checkpoints'), os.path.join(os.getcwd(), 'checkpoints')):
        p = os.path.join(base, 'one_obstacle', 'coopt') if base else ''
        if p and os.path.isfile(os.path.join(p, 'design.json')):
            return p
    return ''


def _demo_overrides(share: str) -> dict:
    try:
        with open(os.path.join(share, 'config', 'bringup.yaml')) as f:
            data = yaml.safe_load(f) or {}
        ov = (data.get('bringup') or {}).get('overrides') or {}
        return {k: v for k, v in ov.items() if isinstance(v, dict)}
    except Exception:
        return {}


def _file_params(path: str) -> dict:
    try:
        with open(path) as f:
            return params_by_node(yaml.safe_load(f))
    except (OSError, yaml.YAMLError):
        return params_by_node({})   # the nodes report an unreadable parameter file themselves


def _check(params_file: str, overrides: dict, per_node: dict) -> None:
    """Raise ``RuntimeError`` if the nodes' parameters cannot work together."""
    merged = _file_params(params_file) if params_file else params_by_node({})
    for exe in NODES:
        merged[exe].update({**overrides.get(exe, {}), **per_node.get(exe, {})})
    why = check_cross_node(merged)          # the tasks' action_max (config/tasks.yaml)
    if why:
        raise RuntimeError(f'origami_bringup.launch.py: {why}')


def _nodes(context: LaunchContext, *args: Any, **kwargs: Any) -> list:
    # lazy: ``launch`` exists only on a full ROS 2 install (module docstring)
    from launch.substitutions import LaunchConfiguration  # noqa: PLC0415
    from launch_ros.actions import Node  # noqa: PLC0415

    share = _share_dir()
    checkpoint = LaunchConfiguration('checkpoint').perform(context) or _default_checkpoint(share)
    params_file = LaunchConfiguration('params_file').perform(context)
    output_dir = LaunchConfiguration('output_dir').perform(context)
    demo = LaunchConfiguration('demo').perform(context).lower() in ('1', 'true', 'yes')
    namespace = LaunchConfiguration('namespace').perform(context).strip('/')
    overrides = _demo_overrides(share) if demo else {}

    task, n_modules = 'one_obstacle', 5
    if checkpoint:
        try:
            with open(os.path.join(checkpoint, 'design.json')) as f:
                design = json.load(f)
            task, n_modules = str(design['task']), int(design['n_modules'])
        except (OSError, ValueError, KeyError):
            pass  # policy_node reports a bad checkpoint clearly at start-up

    per_node = {
        'sim_node': {'task': task, 'n_modules': n_modules},
        'stiffness_scheduler': {'n_modules': n_modules,
                                **({'design_file': checkpoint} if checkpoint else {})},
        'policy_node': {'n_modules': n_modules,
                        **({'checkpoint': checkpoint} if checkpoint else {})},
        'episode_recorder': {'output_dir': output_dir},
    }
    _check(params_file, overrides, per_node)
    try:
        backend = LaunchConfiguration('backend').perform(context)
    except (KeyError, LookupError):      # a context without the argument: the default
        backend = 'sim'
    arm_node, extra = _backend(backend, share, namespace, per_node['sim_node'], context)
    actions = []
    for exe in NODES:
        params = [params_file] if params_file else []
        params.append({**overrides.get(exe, {}), **per_node.get(exe, {})})
        if exe == 'sim_node' and arm_node != 'sim_node':
            params = [params_file] if params_file else []
            params.append(extra['params'])
            exe = arm_node
        actions.append(Node(package=PACKAGE, executable=exe, name=exe, namespace=namespace,
                            output='screen', emulate_tty=True, parameters=params))
    if 'emulators' in extra:
        actions.insert(0, Node(package=PACKAGE, executable='device_emulators',
                               name='device_emulators', namespace=namespace, output='screen',
                               emulate_tty=True, parameters=[extra['emulators']]))
    return actions


def _backend(backend: str, share: str, namespace: str, sim_params: dict,
             context: LaunchContext) -> tuple[str, dict]:
    """The arm node for ``backend:=`` and its parameters (docs/arm_contract.md)."""
    from launch.substitutions import LaunchConfiguration  # noqa: PLC0415

    def arg(name: str) -> str:
        return LaunchConfiguration(name).perform(context)
    common = {'n_modules': sim_params['n_modules'], 'task': sim_params['task']}
    if backend == 'sim':
        return 'sim_node', {}
    if backend == 'mock':
        return 'mock_arm', {'params': {'n_modules': sim_params['n_modules']}}
    arm_config = arg('arm_config')
    if backend == 'hardware':
        missing = [n for n in ('servo_port', 'heater_port', 'arm_config') if not arg(n)]
        if missing:
            raise RuntimeError(f'origami_bringup.launch.py: backend:=hardware needs '
                               f'{", ".join(m + ":=..." for m in missing)} (nothing touches '
                               f'hardware by default)')
        return 'hardware_node', {'params': {**common, 'arm_config': arm_config,
                                            'servo_port': arg('servo_port'),
                                            'heater_port': arg('heater_port')}}
    if backend == 'emulated':
        d = os.path.join('/tmp', f'origami-emulated-{namespace or "arm"}')
        return 'hardware_node', {
            'params': {**common,
                       'arm_config': arm_config or os.path.join(share, 'config', 'arm',
                                                                'nominal.yaml'),
                       'servo_port': os.path.join(d, 'servo_bus'),
                       'heater_port': os.path.join(d, 'heater_board'), 'port_wait_s': 120.0},
            'emulators': {'directory': d, 'tau': 0.1,
                          **({'arm_config': arm_config} if arm_config else {})}}
    raise RuntimeError(f'origami_bringup.launch.py: backend:={backend!r}: choose sim, mock, '
                       f'emulated or hardware')


def generate_launch_description() -> LaunchDescription:
    """The launch description ``ros2 launch`` asks for: the arguments, then the four nodes."""
    # lazy: ``launch`` exists only on a full ROS 2 install (module docstring)
    from launch.actions import DeclareLaunchArgument, OpaqueFunction  # noqa: PLC0415

    from launch import LaunchDescription  # noqa: PLC0415

    share = _share_dir()
    return LaunchDescription([
        DeclareLaunchArgument('checkpoint', default_value='',
                              description='checkpoint directory (default: the shipped '
                                          'checkpoints/one_obstacle/coopt)'),
        DeclareLaunchArgument('params_file',
                              default_value=os.path.join(share, 'config', 'nodes.yaml'),
                              description='ROS 2 parameter file for the four nodes'),
        DeclareLaunchArgument('output_dir', default_value='episodes',
                              description='directory of the MCAP episode recordings'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='ROS namespace of the four nodes and their topics '
                                          '(e.g. arm1; empty: none)'),
        DeclareLaunchArgument('backend', default_value='sim',
                              description='the arm: sim, mock, emulated (the hardware backend on '
                                          'device emulators) or hardware (needs servo_port, '
                                          'heater_port, arm_config); docs/arm_contract.md'),
        DeclareLaunchArgument('servo_port', default_value='',
                              description='backend:=hardware: the Dynamixel bus'),
        DeclareLaunchArgument('heater_port', default_value='',
                              description='backend:=hardware: the heater board'),
        DeclareLaunchArgument('arm_config', default_value='',
                              description='the arm file (required for backend:=hardware)'),
        DeclareLaunchArgument('demo', default_value='true',
                              description='apply the demo overrides of config/bringup.yaml '
                                          '(fast heater lag)'),
        OpaqueFunction(function=_nodes),
    ])
