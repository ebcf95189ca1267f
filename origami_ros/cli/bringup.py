"""``origami-bringup``: the four nodes in one process, one episode, a recording, a verdict.

    origami-bringup                                  # shipped checkpoints/one_obstacle/coopt
    origami-bringup --checkpoint DIR --out DIR --timeout 120
    origami-bringup --live [--port 8765]             # also serve it to Foxglove (live_view)
    origami-bringup --goals "-55,5,45;-45,-10,60"   # any goal: plan, reheat, drive, per goal
    origami-bringup --goals -55,5,45               # (docs/goals.md: every way to type it)

The wheel-only stand-in for ``ros2 launch origami_ros origami_bringup.launch.py`` (which starts
the same nodes as separate processes on a full ROS 2 install). It

1. loads the node parameters from ``config/nodes.yaml`` and the demo overrides from
   ``config/bringup.yaml`` (both read defensively: a missing file or key means the defaults);
2. starts ``sim_node`` (with the checkpoint's task, for ``/collision`` and markers),
   ``stiffness_scheduler`` (target = the checkpoint's design), ``policy_node`` (the checkpoint)
   and ``episode_recorder`` (recording from start-up) in one process on one executor;
3. waits for ``/stiffness_ready`` (the scheduler heats the joints to the design's stiffness),
   lets the policy drive the arm for one episode (the task's ``max_steps`` policy steps, or until
   a collision), waits ``final_wait_s`` for the arm to settle on the last command, and has the
   recorder finish the episode file;
4. reads the recording back (``rosbags``) and prints one JSON object: final tip-goal distance
   (mm), whether the arm collided, success, steps, and the recording's path.

With ``--goals "x,y,z;x,y,z"`` (mm) it runs the any-goal flow instead (:func:`run_goals`):
``checkpoints/<task>/any_goal`` (or ``--checkpoint``), and for each goal in turn a
``/goal_pose`` to the policy node, which plans, releases the tendons, sends the new stiffness
to the scheduler, waits for ``/stiffness_ready`` and drives (:mod:`origami_ros.nodes.policy_node`);
one MCAP per goal (with ``/goal_pose``, ``/target_stiffness``, ``/vsj_heater_setpoints``,
``/vsj_temperature`` and ``/goal_status`` besides the usual topics), one JSON line per goal
with the single episode's fields (``goal_mm``, ``in_goal_region``, ``feasible``, ``steps``,
``done_reason``, ``plan_s``, ``heating_s``, ``episode_s``, ``final_distance_mm``, ``collided``,
``success``, ``recording``, ...) and a summary line. The goal rule of ``docs/goals.md``: a goal
outside the workspace refuses the whole command at once (exit 2, nothing started), one outside
the goal region is warned about and run. The scheduler gets no start-up target: the joints are
heated once per goal, to its plan's stiffness. Exit 0 only if every goal was reached, 1
otherwise (a goal no design reaches included), 2 bad ``--goals``, 130 on Ctrl-C (the summary of
the goals so far is still printed).

Exit status: 0 when the episode succeeded (final distance below the task's ``success_mm``, 3 mm,
and no collision), 1 when it failed, 2 on a configuration error (no checkpoint, wrong arm,
``sim_node``'s ``max_command_step`` below the policy's step limit:
:func:`origami_ros.nodes.check_cross_node`), 3 on timeout, 130 on Ctrl-C (the recording is still
finished properly).

Demo speed: ``config/bringup.yaml`` gives the simulated heaters a time constant of 0.1 s instead of
the physical 5 s (``tau`` of ``sim_node``), so the joints reach the design stiffness in about two
seconds and, as in the offline evaluation, the episode runs on the exact design stiffness.
"""
from __future__ import annotations

import json
import math
import signal
import sys
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from origami_ros.cli import backends
from origami_ros.cli.points import PointParser, parse_points
from origami_ros.control.design_file import read_checkpoint_design
from origami_ros.hardware.faults import FAULT_NAMES, fault_help
from origami_ros.locate import config_dir, default_checkpoint
from origami_ros.model.warmup import warm
from origami_ros.node_support.parameter_schema import load_schema
from origami_ros.node_support.process import StartupError
from origami_ros.nodes import NODES, check_cross_node, node_class, params_by_node

# rclpy, the message types, the nodes and rosbags are imported on first use (_ros_imports), so
# that --help and a bad argument answer at once instead of after ~4 s of imports
rclpy = PoseStamped = String = AnyReader = None
ExternalShutdownException = SingleThreadedExecutor = SignalHandlerOptions = None
param_overrides = QOS_STATUS = None


def _ros_imports() -> None:
    """Import the ROS side of the bringup into this module's globals (once)."""
    global rclpy, PoseStamped, String, AnyReader, ExternalShutdownException
    global SingleThreadedExecutor, SignalHandlerOptions, param_overrides, QOS_STATUS
    if rclpy is not None:
        return
    import rclpy as _rclpy  # noqa: PLC0415
    from geometry_msgs.msg import PoseStamped as _Pose  # noqa: PLC0415
    from rclpy.executors import ExternalShutdownException as _Ext  # noqa: PLC0415
    from rclpy.executors import SingleThreadedExecutor as _Ex  # noqa: PLC0415
    from rclpy.signals import SignalHandlerOptions as _Sig  # noqa: PLC0415
    from rosbags.highlevel import AnyReader as _Reader  # noqa: PLC0415
    from std_msgs.msg import String as _String  # noqa: PLC0415

    from origami_ros.nodes.common import param_overrides as _po  # noqa: PLC0415
    from origami_ros.nodes.policy_node import QOS_STATUS as _qs  # noqa: PLC0415
    (PoseStamped, String, AnyReader, ExternalShutdownException, SingleThreadedExecutor,
     SignalHandlerOptions, param_overrides, QOS_STATUS) = (
        _Pose, _String, _Reader, _Ext, _Ex, _Sig, _po, _qs)
    rclpy = _rclpy


# ------------------------------------------------------------------------------------------
# configuration
# ------------------------------------------------------------------------------------------

def _load_yaml(name: str) -> dict:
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
    out = params_by_node(_load_yaml('nodes'))
    if overrides:
        ov = bringup_settings().get('overrides') or {}
        for n in NODES:
            if isinstance(ov.get(n), dict):
                out[n].update(ov[n])
    return out


def bringup_settings() -> dict:
    """The ``bringup`` block of ``config/bringup.yaml`` (empty when missing or malformed)."""
    b = _load_yaml('bringup').get('bringup') or {}
    return b if isinstance(b, dict) else {}


# ------------------------------------------------------------------------------------------
# reading the episode back
# ------------------------------------------------------------------------------------------

def read_episode(path, namespace: str = '') -> dict:
    """Final tip (mm), collision flag and counts from a recording, via ``rosbags``.

    Args:
        path: the MCAP file.
        namespace: the arm's namespace (``arm1``, ``/arm1`` or empty).

    Returns:
        ``final_tip_mm`` (3 values or None), ``tip_count``, ``collided``, ``command_count``.
    """
    _ros_imports()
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


# ------------------------------------------------------------------------------------------
# the run
# ------------------------------------------------------------------------------------------

def _resolve_checkpoint(checkpoint: str | None, task: str,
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


def _spin_until(ex, pred, deadline: float) -> bool:
    """Spin ``ex`` until ``pred()`` holds (True) or ``time.monotonic()`` passes ``deadline``."""
    while not pred():
        if time.monotonic() > deadline:
            return False
        ex.spin_once(timeout_sec=0.05)
    return True


def run(checkpoint: str | None = None, out: str | None = None,
        timeout: float | None = None, extra: dict[str, dict[str, Any]] | None = None,
        log=None, namespace: str = '', live_port: int | None = None, backend: str = 'sim',
        arm_config: str | None = None, servo_port: str | None = None,
        heater_port: str | None = None, fault: str | None = None,
        fault_at: float = 2.0) -> dict:
    """Run one episode; returns the result dict (also with ``exit_code``).

    Args:
        checkpoint: checkpoint directory (default: the shipped one of config/bringup.yaml).
        out: directory of the recording.
        timeout: seconds for the whole run.
        extra: more parameter overrides, ``{node: {name: value}}``.
        log: ``log(text)`` for progress lines (default: stderr).
        namespace: ROS namespace of all four nodes (``arm1``; empty: none), so that several
            arms can run on one domain.
        live_port: also start ``live_view`` serving Foxglove on this port (None: no live view).
        backend: the arm: ``sim``, ``mock``, ``emulated`` or ``hardware``
            (:mod:`origami_ros.cli.backends`).
        arm_config: the arm file (``hardware``; also the emulated arm for ``emulated``).
        servo_port: the Dynamixel bus's port (``hardware``).
        heater_port: the heater board's port (``hardware``).
        fault: a fault of :data:`origami_ros.hardware.faults.FAULTS` to inject (``emulated``).
        fault_at: seconds after the policy starts at which it is injected.

    Returns:
        The result (see the module docstring), with ``exit_code``.
    """
    log = log or (lambda s: print(f'[bringup] {s}', file=sys.stderr, flush=True))
    _ros_imports()
    t_start = time.monotonic()
    bs = bringup_settings()
    checkpoint, design, error = _resolve_checkpoint(
        checkpoint, str(bs.get('task', 'one_obstacle')), str(bs.get('design', 'coopt')))
    if error:
        return {'exit_code': 2, 'error': error}
    n = int(design['n_modules'])
    from origami_ros.envs.tasks import load_task  # noqa: PLC0415 - numba: not for --help
    task = load_task(design['task'], n)
    out = str(Path(out or bs.get('out', 'out/bringup')).expanduser().resolve())
    timeout = float(timeout if timeout is not None else bs.get('timeout_s', 180.0))
    final_wait = float(bs.get('final_wait_s', 0.3))

    params = node_parameters()
    params['sim_node'].update(n_modules=n, task=design['task'])
    params['stiffness_scheduler'].update(n_modules=n, design_file=checkpoint)
    params['stiffness_scheduler'].pop('target_stiffness', None)
    params['policy_node'].update(n_modules=n, checkpoint=checkpoint)
    params['episode_recorder'].update(output_dir=out, auto_start=True, n_modules=n,
                                      task=design['task'])
    params['episode_recorder']['topics'] = backends.recorder_topics(
        params['episode_recorder'].get('topics')
        or load_schema('episode_recorder').defs['topics'].default)
    if fault is not None and backend != 'emulated':
        return {'exit_code': 2, 'error': '--fault needs --backend emulated'}
    if fault is not None and fault not in FAULT_NAMES:
        return {'exit_code': 2, 'error': f'--fault {fault!r}: unknown (see --fault help)'}
    setup = backends.prepare(backend, params, out, namespace.strip('/') and
                             '/' + namespace.strip('/'), bs, arm_config, servo_port,
                             heater_port, log)
    if setup.error:
        return {'exit_code': 2, 'error': setup.error, 'backend': backend}
    names = [setup.arm_name if nm == 'sim_node' else nm for nm in NODES]
    if setup.arm_name == 'hardware_node':   # devices last: their watchdogs run from start-up
        names = [nm for nm in names if nm != 'hardware_node'] + ['hardware_node']
    if live_port is not None:
        names.append('live_view')
        params['live_view'] = {**params.get('live_view', {}), 'n_modules': n,
                               'task': design['task'], 'port': int(live_port)}
    for k, v in (extra or {}).items():
        params.setdefault(k, {}).update(v)
    why = check_cross_node(params, float(task.action_max_mm))
    if why:
        return {'exit_code': 2, 'error': why}

    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    # the model's kernels first (compiled once per installation, else loaded from the cache),
    # so that the heating time below is the joints' and not the compiler's
    compile_s = warm(n, log=log)

    # Ctrl-C / SIGTERM arrive as KeyboardInterrupt in this thread (not through rclpy's handler,
    # which would shut the context down under the executor), so the nodes are destroyed in order
    # and the recorder finishes its file while the context is still valid.
    rclpy.init(args=['origami-bringup'], signal_handler_options=SignalHandlerOptions.NO)
    old_term = None
    try:
        def _term(*_):
            raise KeyboardInterrupt
        old_term = signal.signal(signal.SIGTERM, _term)
    except (ValueError, OSError):  # not the main thread
        pass
    nodes = []
    result: dict = {'checkpoint': checkpoint, 'task': design['task'], 'n_modules': n,
                    'backend': backend}
    try:
        try:
            log(f'checkpoint {checkpoint} (task {design["task"]}, {n} modules)'
                + (f', namespace {ns}' if ns else ''))
            for name in names:
                nodes.append(node_class(name)(namespace=ns or None,
                                              parameter_overrides=param_overrides(params[name])))
            by = dict(zip(names, nodes))
            sim, pol, rec = by[setup.arm_name], by['policy_node'], by['episode_recorder']
            t_heat = time.monotonic()
            faults = None
            if fault is not None:
                client = rclpy.create_node('bringup_faults', namespace=ns or None)
                nodes.append(client)
                faults = backends.FaultRun(fault, fault_at, client, sim, log)
        except StartupError as e:
            result.update(exit_code=2, error=str(e))
            return result
        ex = SingleThreadedExecutor()
        for nd in nodes:
            ex.add_node(nd)
        spin_until = partial(_spin_until, ex)

        deadline = t_start + timeout
        log('waiting for /stiffness_ready (heating the joints to the design stiffness)')
        if not spin_until(lambda: pol.ready, deadline):
            result.update(exit_code=3, error='timeout waiting for /stiffness_ready')
            return result
        t_ready = time.monotonic()
        log(f'/stiffness_ready after {t_ready - t_heat:.1f} s of heating; the policy drives the '
            f'arm ({pol.ctl.max_steps} steps at {pol.params.rate_hz:g} Hz)')
        if faults is not None:
            faults.start()

            def episode_over():
                faults.tick()
                return pol.ctl.done and (not faults.sent or faults.settled)
        else:
            def episode_over():
                return pol.ctl.done
        if not spin_until(episode_over, deadline):
            result.update(exit_code=3, error=f'timeout after {pol.ctl.steps} policy steps')
            if faults is not None:
                result.update(faults.result())
            return result
        t_done = time.monotonic()
        spin_until(lambda: False, time.monotonic() + final_wait)     # settle on the last command
        eq_tip = backends.arm_tip_mm(sim)
        # the recorder finishes the episode stop_delay after /episode_done
        if not spin_until(lambda: bool(rec.finished), time.monotonic() + 10.0):
            rec.stop_episode('bringup')
        path = rec.finished[-1] if rec.finished else None
        goal = np.asarray(pol.ctl.goal_mm, float)
        dist_live = float(np.linalg.norm(eq_tip - goal))
        result.update(steps=pol.ctl.steps, done_reason=pol.ctl.done_reason,
                      goal_mm=goal.round(3).tolist(),
                      policy_rate_hz=pol.params.rate_hz, sim_rate_hz=sim.params.rate_hz,
                      compile_s=round(compile_s, 2), heating_s=round(t_ready - t_heat, 2),
                      episode_s=round(t_done - t_ready, 2))
        rec_info = read_episode(path, ns) if path is not None else {}
        tip = rec_info.get('final_tip_mm') or eq_tip.tolist()
        dist = float(np.linalg.norm(np.asarray(tip) - goal))
        collided = bool(rec_info.get('collided', False)) or pol.ctl.done_reason == 'collision'
        success = dist < float(task.success_mm) and not collided
        inf = np.asarray(pol.inference_times or [math.nan]) * 1e3
        if faults is not None:
            rf = backends.recorded_faults(path) if path is not None else {}
            fr = faults.result()
            named = fault in rf.get('diagnostics_errors', []) or not faults.spec.safe_state
            in_arm_fault = any(a.startswith(fault) for a in rf.get('arm_fault', [])) or \
                not faults.spec.safe_state
            took_over = rf.get('tip_sources', {}).get('model', 0) > 0
            ok = fr.get('fault_detected_s') is not None and named and in_arm_fault and (
                fr.get('safe_state_s') is not None if faults.spec.safe_state else took_over)
            if faults.spec.comm and fr.get('safe_state_s') is not None:
                ok = ok and fr['safe_state_s'] <= 0.1
            result.update(fr, recorded=rf, recording=str(path) if path else None,
                          emulator_alive=setup.emulator_alive, episode_reason=pol.ctl.done_reason,
                          steps=pol.ctl.steps, safe_state_ok=ok, exit_code=0 if ok else 1)
            return result
        result.update(final_tip_mm=np.round(tip, 3).tolist(), final_distance_mm=round(dist, 3),
                      final_distance_live_mm=round(dist_live, 3), collided=collided,
                      success=success, success_mm=float(task.success_mm),
                      recording=str(path) if path else None,
                      recorded_tip_poses=rec_info.get('tip_count'),
                      recorded_commands=rec_info.get('command_count'),
                      inference_median_ms=round(float(np.median(inf)), 3),
                      exit_code=0 if success else 1)
        return result
    except (KeyboardInterrupt, ExternalShutdownException):
        result.update(exit_code=130, error='interrupted')
        return result
    except Exception as e:  # rclpy errors during an external shutdown, etc.
        result.update(exit_code=1, error=f'{type(e).__name__}: {e}')
        return result
    finally:
        result['wall_s'] = round(time.monotonic() - t_start, 2)
        for nd in reversed(nodes):
            try:
                nd.destroy_node()                # the recorder finishes its file here
            except Exception as e:  # pragma: no cover
                log(f'destroying {nd.get_name()} failed: {e}')
        rec = dict(zip(names, nodes)).get('episode_recorder')
        if rec is not None and rec.finished and not result.get('recording'):
            result['recording'] = str(rec.finished[-1])
        rclpy.try_shutdown()
        setup.close()
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)


ANY_GOAL_TOPICS = ['goal_pose', 'target_stiffness', 'vsj_heater_setpoints', 'vsj_temperature',
                   'goal_status']


def parse_goals(text: str) -> list:
    """``"x,y,z;x,y,z"`` (mm) -> list of (3,) arrays; ``ValueError`` naming the bad entry."""
    return parse_points(text, '--goals')


def check_goals(goals, spec) -> tuple[list, str]:
    """The goal rule (``docs/goals.md``) for every goal before anything starts.

    Returns:
        ``(verdicts, error)``: ``error`` names the first goal outside the workspace (the whole
        command is then refused at once, exit status 2, with the closest reachable point known).
    """
    from origami_ros.design.goal_rules import check_run_time_goal  # noqa: PLC0415
    verdicts = [check_run_time_goal(g, spec) for g in goals]
    for i, v in enumerate(verdicts):
        if v.refused:
            return verdicts, f'--goals entry {i + 1}: {v.message}'
    return verdicts, ''


class _Interrupt:
    """SIGINT / SIGTERM raise ``KeyboardInterrupt`` once; later ones are ignored (teardown)."""

    def __init__(self):
        self.hit = False
        self._old: dict = {}

    def _handler(self, signum, frame):
        if self.hit:
            return
        self.hit = True
        raise KeyboardInterrupt

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handler)
            except (ValueError, OSError):  # not the main thread
                pass
        return self

    def quiet(self) -> None:
        """From now on every signal is ignored (the nodes are being destroyed)."""
        self.hit = True

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            try:
                signal.signal(sig, old)
            except (ValueError, OSError):  # pragma: no cover
                pass
        return False


def run_goals(goals, checkpoint: str | None = None, out: str | None = None,
              timeout: float | None = None, emit=None, log=None, namespace: str = '',
              extra: dict | None = None, scene: str | None = None) -> dict:
    """The any-goal flow for each goal in turn (module docstring); returns the summary.

    Args:
        goals: goals (3,) in mm.
        checkpoint: an any-goal checkpoint (default ``checkpoints/<task>/any_goal``, task of
            config/bringup.yaml).
        out: directory of the recordings.
        timeout: seconds per goal.
        emit: ``emit(dict)`` for each goal's result line (default: print JSON).
        log: ``log(text)`` for progress lines (default: stderr).
        namespace: ROS namespace of the nodes.
        extra: more parameter overrides, ``{node: {name: value}}`` (``--arm-config``).
        scene: a scene file (``docs/scenes.md``): the sim node, the planner and the guard use
            its boxes instead of the task's walls (``scene_file`` of ``sim_node`` and
            ``policy_node``; the sim node publishes it on ``/scene``, which is recorded).

    Returns:
        The summary (``goals``, ``feasible``, ``reached``, ``exit_code``, ...).
    """
    log = log or (lambda s: print(f'[bringup] {s}', file=sys.stderr, flush=True))
    emit = emit or (lambda d: print(json.dumps(d), flush=True))
    t_start = time.monotonic()
    bs = bringup_settings()
    checkpoint, design, error = _resolve_checkpoint(
        checkpoint, str(bs.get('task', 'one_obstacle')), 'any_goal')
    if error:
        return {'exit_code': 2, 'error': error}
    if not design.get('any_goal'):
        return {'exit_code': 2, 'error': f'checkpoint {checkpoint} is not an any-goal checkpoint'}
    n = int(design['n_modules'])
    from origami_ros.envs.tasks import load_task  # noqa: PLC0415 - numba: not for --help
    task = load_task(design['task'], n)
    verdicts, why = check_goals(goals, task)
    if why:
        return {'exit_code': 2, 'error': why, 'checkpoint': checkpoint, 'task': design['task']}
    for i, v in enumerate(verdicts):
        if v.message:
            log(f'warning: goal {i + 1}: {v.message}')
    _ros_imports()
    out = str(Path(out or bs.get('out', 'out/bringup')).expanduser().resolve())
    per_goal = float(timeout if timeout is not None else 120.0)
    params = node_parameters()
    params['sim_node'].update(n_modules=n, task=design['task'])
    # no start-up target: the joints are heated once, to each goal's planned stiffness (the
    # checkpoint's fixed design would be heated first and then left at once)
    params['stiffness_scheduler'].update(n_modules=n)
    params['stiffness_scheduler'].pop('target_stiffness', None)
    params['stiffness_scheduler'].pop('design_file', None)
    params['policy_node'].update(n_modules=n, checkpoint=checkpoint)
    if scene:
        from origami_ros.envs.scene import SceneError, load_scene  # noqa: PLC0415 - lazy
        try:
            load_scene(scene)
        except SceneError as e:
            return {'exit_code': 2, 'error': str(e)}
        scene = str(Path(scene).expanduser().resolve())
        params['sim_node']['scene_file'] = scene
        params['policy_node']['scene_file'] = scene
    # the recorder's topics: config/nodes.yaml's if it names them, else its schema default
    topics = list(params['episode_recorder'].get('topics')
                  or load_schema('episode_recorder').defs['topics'].default)
    params['episode_recorder'].update(output_dir=out, auto_start=False, file_prefix='goal',
                                      topics=topics + [t for t in ANY_GOAL_TOPICS
                                                       if t not in topics])
    for k, v in (extra or {}).items():
        params.setdefault(k, {}).update(v)
    why = check_cross_node(params, float(task.action_max_mm))
    if why:
        return {'exit_code': 2, 'error': why}
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    nodes = []
    summary: dict = {'checkpoint': checkpoint, 'task': design['task'], 'goals': len(goals)}
    results: list = []
    with _Interrupt() as intr:
        rclpy.init(args=['origami-bringup'], signal_handler_options=SignalHandlerOptions.NO)
        try:
            _goal_loop(goals, verdicts, params, ns, nodes, results, per_goal, task, emit, log)
            summary.update(_summary(results, len(goals)))
        except (KeyboardInterrupt, ExternalShutdownException):
            intr.quiet()
            summary.update(_summary(results, len(goals)), exit_code=130, error='interrupted',
                           interrupted_at_goal=len(results) + 1)
        except _StartFailed as e:
            summary.update(exit_code=2, error=str(e))
        finally:
            intr.quiet()
            for nd in reversed(nodes):
                try:
                    nd.destroy_node()           # the recorder finishes its file here
                except Exception as e:  # pragma: no cover
                    log(f'destroying {nd.get_name()} failed: {e}')
            rclpy.try_shutdown()
    summary['wall_s'] = round(time.monotonic() - t_start, 2)
    return summary


class _StartFailed(RuntimeError):
    pass


def _summary(results: list, n_goals: int) -> dict:
    feas = [r for r in results if r['feasible']]
    reached = [r for r in feas if r['success']]
    timeouts = [r for r in results if 'error' in r]
    # as origami-reach: 0 only when every goal was reached (a goal no design reaches counts
    # as not reached, exit 1)
    return {'feasible': len(feas), 'reached': len(reached), 'timeouts': len(timeouts),
            'done': len(results),
            'exit_code': 0 if len(reached) == n_goals == len(results) else 1}


def _goal_loop(goals, verdicts, params, ns, nodes, results, per_goal, task, emit, log) -> None:
    try:
        for name in NODES:
            nodes.append(node_class(name)(namespace=ns or None,
                                          parameter_overrides=param_overrides(params[name])))
    except StartupError as e:
        raise _StartFailed(str(e)) from None
    by = dict(zip(NODES, nodes))
    rec, pol = by['episode_recorder'], by['policy_node']
    client = rclpy.create_node('bringup_goals', namespace=ns or None)
    nodes.append(client)
    pub_goal = client.create_publisher(PoseStamped, 'goal_pose', 10)
    statuses: list = []            # (monotonic receive time, status)
    client.create_subscription(String, 'goal_status',
                               lambda m: statuses.append((time.monotonic(), json.loads(m.data))),
                               QOS_STATUS)
    ex = SingleThreadedExecutor()
    for nd in nodes:
        ex.add_node(nd)
    spin_until = partial(_spin_until, ex)

    spin_until(lambda: pub_goal.get_subscription_count() > 0, time.monotonic() + 10.0)
    for i, (g, verdict) in enumerate(zip(goals, verdicts)):
        gid = i + 1
        t_goal = time.monotonic()
        path = rec.start_episode()
        spin_until(lambda: False, time.monotonic() + 0.3)   # recorder subscriptions settle
        msg = PoseStamped()
        msg.header.frame_id = str(params['policy_node'].get('frame_id', 'base_link'))
        msg.header.stamp = client.get_clock().now().to_msg()
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) * 1e-3
                                                                         for v in g)
        msg.pose.orientation.w = 1.0
        log(f'goal {gid}: {np.round(g, 2).tolist()} mm')
        pub_goal.publish(msg)

        def mine(gid=gid):
            return [(t, s) for t, s in statuses if s.get('goal_id') == gid]

        def final(gid=gid):
            return next((s for _, s in mine(gid) if s.get('status') in ('done', 'refused')),
                        None)
        ok = spin_until(lambda: final() is not None, time.monotonic() + per_goal)
        st = final() or {}
        if st.get('status') == 'done':       # the recorder stops stop_delay after done
            spin_until(lambda: rec.writer is None, time.monotonic() + 5.0)
        rec.stop_episode(f'goal {gid}')
        res = _goal_result(g, verdict, st, mine(gid), str(path), task, ns, pol)
        if not ok:
            res['error'] = f'timeout after {per_goal:g} s'
        res['wall_s'] = round(time.monotonic() - t_goal, 2)
        results.append(res)
        emit(res)


def _goal_result(g, verdict, st: dict, mine: list, path: str, task, ns: str, pol) -> dict:
    """One goal's JSON line: the fields of the single-episode line (module docstring)."""
    at = {}
    for t, s in mine:
        at.setdefault(s.get('status'), t)
    done = st.get('status') == 'done'

    def span(a, b):
        return round(at[b] - at[a], 2) if a in at and b in at else None
    res = {'goal_mm': np.round(g, 4).tolist(), **verdict.fields(), 'feasible': done,
           'steps': int(st.get('steps', 0) or 0),
           'done_reason': st.get('reason') or ('refused' if st.get('status') == 'refused'
                                               else None),
           'plan_s': st.get('plan_s'), 'heating_s': span('heating', 'driving'),
           'episode_s': span('driving', 'done'),
           'stiffness': st.get('stiffness'), 'final_tip_mm': st.get('final_tip_mm'),
           'final_distance_mm': st.get('final_distance_mm'),
           'collided': bool(st.get('collided', False)),
           'success': bool(st.get('success', False)), 'success_mm': float(task.success_mm),
           'recording': path, 'policy_rate_hz': pol.params.rate_hz}
    if res['plan_s'] is None:
        res['plan_s'] = span('planning', 'releasing' if done else 'refused')
    if st.get('status') == 'refused':
        res['closest_tip_mm'] = st.get('closest_tip_mm')
        res['closest_distance_mm'] = st.get('closest_distance_mm')
    if done and Path(path).is_file():
        info = read_episode(path, ns)
        res.update(recorded_tip_poses=info.get('tip_count'),
                   recorded_commands=info.get('command_count'))
    return res


def build_parser() -> PointParser:
    """The command line (module docstring)."""
    ap = PointParser(prog='origami-bringup', description=__doc__.split('\n')[0])
    ap.add_argument('--checkpoint', default=None,
                    help='checkpoint directory (default: the shipped '
                         'checkpoints/one_obstacle/coopt)')
    ap.add_argument('--out', default=None, help='directory of the recording (default out/bringup)')
    ap.add_argument('--timeout', type=float, default=None,
                    help='seconds for the whole run (default 180, config/bringup.yaml)')
    ap.add_argument('--policy-rate', type=float, default=None, help='override policy rate_hz')
    ap.add_argument('--namespace', default='',
                    help='ROS namespace of the four nodes (e.g. arm1: /arm1/tip_pose, ...)')
    ap.add_argument('--live', action='store_true',
                    help='also serve the arm to Foxglove (live_view, ws://127.0.0.1:PORT)')
    ap.add_argument('--port', default=None,
                    help='with --live: the live view\'s TCP port (default 8765); with --backend '
                         'hardware: the Dynamixel bus\'s serial port (same as --servo-port)')
    ap.add_points('--goals', default=None,
                  help='any goal: "x,y,z;x,y,z" in mm (e.g. --goals "-45,5,55;-50,0,50"), run '
                       'in turn with the any-goal checkpoint')
    ap.add_argument('--goal-timeout', type=float, default=120.0,
                    help='seconds per goal with --goals (default 120)')
    ap.add_argument('--backend', default='sim', choices=backends.BACKEND_CHOICES,
                    help='the arm: sim (default), mock (commands echoed), emulated (the '
                         'hardware backend on device emulators), hardware (needs --servo-port / '
                         '--port, --heater-port and --arm-config)')
    ap.add_argument('--servo-port', default=None,
                    help='--backend hardware: the Dynamixel bus (e.g. /dev/ttyUSB0); --port is '
                         'the same when --live is not given')
    ap.add_argument('--heater-port', default=None,
                    help='--backend hardware: the heater board (e.g. /dev/ttyACM0)')
    ap.add_argument('--arm-config', default=None,
                    help='the arm file (docs/calibration.md): the arm the simulator (sim) or the '
                         'emulators (emulated) run, required for --backend hardware; also the '
                         'controller\'s model unless --controller-arm-config')
    ap.add_argument('--controller-arm-config', default=None,
                    help='arm file the controller uses as its model: the policy node\'s '
                         'planner, guard, observation and tendon offsets, the stiffness '
                         'scheduler\'s curve (and hardware_node\'s estimate with --backend '
                         'emulated|hardware) (default: --arm-config)')
    ap.add_argument('--fault', default=None,
                    help='--backend emulated: inject this fault during the episode; '
                         '"--fault help" lists them')
    ap.add_argument('--fault-at', type=float, default=2.0,
                    help='seconds after the policy starts at which --fault is injected (2)')
    ap.add_argument('--scene', default=None,
                    help="with --goals: a scene file (docs/scenes.md) replacing the task's walls")
    return ap


def main(argv: list[str] | None = None) -> int:
    """Run the command (console script ``origami-bringup``); returns the exit status."""
    args = build_parser().parse_args(argv)
    if args.fault == 'help':
        print(fault_help())
        return 0
    if args.live:
        try:
            args.port = int(args.port or 8765)
        except ValueError:
            print(f'origami-bringup: --port {args.port!r} with --live must be a TCP port',
                  file=sys.stderr)
            return 2
    elif args.port is not None and args.servo_port is None:
        args.servo_port = args.port
    extra: dict = {}
    for flag, path in (('--arm-config', args.arm_config),
                       ('--controller-arm-config', args.controller_arm_config)):
        if path and not Path(path).expanduser().is_file():
            print(f'origami-bringup: {flag} {path} does not exist', file=sys.stderr)
            return 2
    if args.arm_config:
        extra['sim_node'] = {'arm_config': str(Path(args.arm_config).expanduser().resolve())}
    ctrl = args.controller_arm_config or args.arm_config
    if ctrl:     # the controller's arm file: the policy's model and the scheduler's curve
        c = str(Path(ctrl).expanduser().resolve())
        extra['policy_node'] = {'arm_config': c}
        extra['stiffness_scheduler'] = {'arm_config': c}
        if args.backend in ('emulated', 'hardware'):    # the host's estimate (the emulators
            extra['hardware_node'] = {'arm_config': c}  # run --arm-config)
    if args.goals is not None:
        res = run_goals(args.goals, args.checkpoint, args.out, args.goal_timeout,
                        namespace=args.namespace, extra=extra, scene=args.scene)
        if res.get('exit_code') == 130:
            # interrupted: the summary is printed; a planner still running finishes within its
            # time limit while Python exits, and a second Ctrl-C then must not interrupt that
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, signal.SIG_IGN)
        if 'error' in res and res.get('exit_code') == 2:
            print(f'origami-bringup: {res["error"]}', file=sys.stderr)
        print(json.dumps({'summary': res}), flush=True)
        return int(res.get('exit_code', 1))
    if args.scene is not None:
        print('origami-bringup: --scene needs --goals (an any-goal checkpoint plans around the '
              "scene; the paper checkpoints were trained for their task's walls)",
              file=sys.stderr)
        return 2
    if args.policy_rate is not None:
        extra.setdefault('policy_node', {})['rate_hz'] = float(args.policy_rate)
    res = run(args.checkpoint, args.out, args.timeout, extra, namespace=args.namespace,
              live_port=args.port if args.live else None, backend=args.backend,
              arm_config=args.arm_config, servo_port=args.servo_port,
              heater_port=args.heater_port, fault=args.fault, fault_at=args.fault_at)
    if res.get('exit_code') == 2 and 'error' in res:
        print(f'origami-bringup: {res["error"]}', file=sys.stderr)
    code = int(res.get('exit_code', 1))
    print(json.dumps(res), flush=True)
    return code


if __name__ == '__main__':
    raise SystemExit(main())
