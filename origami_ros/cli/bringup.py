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
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from origami_ros.cli import backends
from origami_ros.cli.bringup_config import (
    bringup_settings,
    configured_recorder_topics,
    destroy_nodes,
    finish_parameters,
    node_parameters,
    read_episode,
    resolve_checkpoint,
    ros,
    run_parameters,
    spin_until,
    stderr_log,
)
from origami_ros.cli.bringup_goals import ANY_GOAL_TOPICS, check_goals, parse_goals, run_goals
from origami_ros.cli.points import PointParser
from origami_ros.hardware.faults import FAULT_NAMES, fault_help
from origami_ros.model.warmup import warm
from origami_ros.node_support.process import RaiseOnSignal, StartupError
from origami_ros.nodes import NODES, node_class

if TYPE_CHECKING:
    from origami_ros.envs.tasks import TaskSpec
    from origami_ros.nodes.policy_node import PolicyNode

# the public face of the command (tests, benchmarks and tools use these names from here)
__all__ = ['run', 'run_goals', 'main', 'build_parser', 'node_parameters', 'bringup_settings',
           'read_episode', 'resolve_checkpoint', 'parse_goals', 'check_goals', 'ANY_GOAL_TOPICS']


def run(checkpoint: str | None = None, out: str | None = None, timeout: float | None = None,
        extra: dict[str, dict[str, Any]] | None = None, log: Callable[[str], None] | None = None,
        namespace: str = '', live_port: int | None = None, backend: str = 'sim',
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
    log = log or stderr_log
    t_start = time.monotonic()
    prep = _prepare(checkpoint, out, timeout, extra, namespace, live_port, backend,
                    (arm_config, servo_port, heater_port), fault, log)
    if 'error' in prep:
        return prep
    design, setup, names = prep['design'], prep['setup'], prep['names']
    n, R = int(design['n_modules']), ros()
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    # the model's kernels first (compiled once, else loaded from the cache): the heating time
    # below is then the joints' and not the compiler's
    compile_s = warm(n, log=log)
    # Ctrl-C / SIGTERM: KeyboardInterrupt here, not rclpy's handler (it would shut the context
    # down under the executor): the nodes are destroyed in order, the recording finished
    R.rclpy.init(args=['origami-bringup'], signal_handler_options=R.SignalHandlerOptions.NO)
    signals = RaiseOnSignal().install()
    nodes = []
    result: dict = {'checkpoint': prep['checkpoint'], 'task': design['task'], 'n_modules': n,
                    'backend': backend}
    try:
        log(f'checkpoint {prep["checkpoint"]} (task {design["task"]}, {n} modules)'
            + (f', namespace {ns}' if ns else ''))
        try:
            by, faults = _start_nodes(nodes, names, prep['params'], ns, setup, fault, fault_at,
                                      log)
        except StartupError as e:
            result.update(exit_code=2, error=str(e))
            return result
        ex = R.SingleThreadedExecutor()
        for nd in nodes:
            ex.add_node(nd)
        result['compile_s'] = round(compile_s, 2)
        _episode(partial(spin_until, ex), by, setup, prep['task'], faults,
                 t_start + prep['timeout'], float(prep['final_wait']), ns, result, log)
        return result
    except (KeyboardInterrupt, R.ExternalShutdownException):
        signals.quiet()
        result.update(exit_code=130, error='interrupted')
        return result
    except Exception as e:  # rclpy errors during an external shutdown, etc.
        result.update(exit_code=1, error=f'{type(e).__name__}: {e}')
        return result
    finally:
        result['wall_s'] = round(time.monotonic() - t_start, 2)
        signals.quiet()
        destroy_nodes(nodes, log)
        rec = dict(zip(names, nodes)).get('episode_recorder')
        if rec is not None and rec.finished and not result.get('recording'):
            result['recording'] = str(rec.finished[-1])
        R.rclpy.try_shutdown()
        setup.close()
        signals.restore()


def _start_nodes(nodes: list, names: list, params: dict, ns: str, setup: backends.BackendSetup,
                 fault: str | None, fault_at: float,
                 log: Callable[[str], None]) -> tuple[dict, backends.FaultRun | None]:
    """Start the nodes (appended to ``nodes`` as they start) and the fault injection, if any.

    Returns:
        ``({name: node}, the fault run or None)``.

    Raises:
        StartupError: a node refused its parameters.
    """
    R = ros()
    for name in names:
        nodes.append(node_class(name)(namespace=ns or None,
                                      parameter_overrides=R.param_overrides(params[name])))
    by = dict(zip(names, nodes))
    faults = None
    if fault is not None:
        client = R.rclpy.create_node('bringup_faults', namespace=ns or None)
        nodes.append(client)
        faults = backends.FaultRun(fault, fault_at, client, by[setup.arm_name], log)
    return by, faults


def _prepare(checkpoint: str | None, out: str | None, timeout: float | None,
             extra: dict[str, dict[str, Any]] | None, namespace: str, live_port: int | None,
             backend: str, ports: tuple, fault: str | None,
             log: Callable[[str], None]) -> dict:
    """The checkpoint, its task, the nodes to start and their parameters, or the error.

    ``ports``: ``(arm_config, servo_port, heater_port)`` of the backend.
    """
    bs = bringup_settings()
    checkpoint, design, error = resolve_checkpoint(
        checkpoint, str(bs.get('task', 'one_obstacle')), str(bs.get('design', 'coopt')))
    if error:
        return {'exit_code': 2, 'error': error}
    n = int(design['n_modules'])
    from origami_ros.envs.tasks import load_task  # noqa: PLC0415 - numba: not for --help
    task = load_task(design['task'], n)
    out = str(Path(out or bs.get('out', 'out/bringup')).expanduser().resolve())
    params = run_parameters(design, checkpoint, heat_design=True)
    params['episode_recorder'].update(output_dir=out, auto_start=True, n_modules=n,
                                      task=design['task'])
    params['episode_recorder']['topics'] = backends.recorder_topics(
        configured_recorder_topics(params))
    if fault is not None and backend != 'emulated':
        return {'exit_code': 2, 'error': '--fault needs --backend emulated'}
    if fault is not None and fault not in FAULT_NAMES:
        return {'exit_code': 2, 'error': f'--fault {fault!r}: unknown (see --fault help)'}
    setup = backends.prepare(backend, params, out, namespace.strip('/') and
                             '/' + namespace.strip('/'), bs, *ports, log)
    if setup.error:
        return {'exit_code': 2, 'error': setup.error, 'backend': backend}
    names = [setup.arm_name if nm == 'sim_node' else nm for nm in NODES]
    if setup.arm_name == 'hardware_node':   # devices last: their watchdogs run from start-up
        names = [nm for nm in names if nm != 'hardware_node'] + ['hardware_node']
    if live_port is not None:
        names.append('live_view')
        params['live_view'] = {**params.get('live_view', {}), 'n_modules': n,
                               'task': design['task'], 'port': int(live_port)}
    why = finish_parameters(params, extra, float(task.action_max_mm))
    if why:
        setup.close()
        return {'exit_code': 2, 'error': why}
    return {'checkpoint': checkpoint, 'design': design, 'task': task, 'params': params,
            'setup': setup, 'names': names,
            'timeout': float(timeout if timeout is not None else bs.get('timeout_s', 180.0)),
            'final_wait': float(bs.get('final_wait_s', 0.3))}


def _episode(spin: Callable[[Callable[[], bool], float], bool], by: dict,
             setup: backends.BackendSetup, task: TaskSpec, faults: backends.FaultRun | None,
             deadline: float, final_wait: float, ns: str, result: dict,
             log: Callable[[str], None]) -> None:
    """Heat, drive one episode, settle, finish the recording; the outcome into ``result``."""
    sim, pol, rec = by[setup.arm_name], by['policy_node'], by['episode_recorder']
    t_heat = time.monotonic()
    log('waiting for /stiffness_ready (heating the joints to the design stiffness)')
    if not spin(lambda: pol.ready, deadline):
        result.update(exit_code=3, error='timeout waiting for /stiffness_ready')
        return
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
    if not spin(episode_over, deadline):
        result.update(exit_code=3, error=f'timeout after {pol.ctl.steps} policy steps')
        if faults is not None:
            result.update(faults.result())
        return
    t_done = time.monotonic()
    spin(lambda: False, time.monotonic() + final_wait)     # settle on the last command
    eq_tip = backends.arm_tip_mm(sim)
    # the recorder finishes the episode stop_delay after /episode_done
    if not spin(lambda: bool(rec.finished), time.monotonic() + 10.0):
        rec.stop_episode('bringup')
    path = rec.finished[-1] if rec.finished else None
    goal = np.asarray(pol.ctl.goal_mm, float)
    result.update(steps=pol.ctl.steps, done_reason=pol.ctl.done_reason,
                  goal_mm=goal.round(3).tolist(),
                  policy_rate_hz=pol.params.rate_hz, sim_rate_hz=sim.params.rate_hz,
                  compile_s=result.pop('compile_s'), heating_s=round(t_ready - t_heat, 2),
                  episode_s=round(t_done - t_ready, 2))
    if faults is not None:
        result.update(_fault_outcome(faults, path, setup, pol))
        return
    rec_info = read_episode(path, ns) if path is not None else {}
    tip = rec_info.get('final_tip_mm') or eq_tip.tolist()
    dist = float(np.linalg.norm(np.asarray(tip) - goal))
    collided = bool(rec_info.get('collided', False)) or pol.ctl.done_reason == 'collision'
    success = dist < float(task.success_mm) and not collided
    inf = np.asarray(pol.inference_times or [math.nan]) * 1e3
    result.update(final_tip_mm=np.round(tip, 3).tolist(), final_distance_mm=round(dist, 3),
                  final_distance_live_mm=round(float(np.linalg.norm(eq_tip - goal)), 3),
                  collided=collided, success=success, success_mm=float(task.success_mm),
                  recording=str(path) if path else None,
                  recorded_tip_poses=rec_info.get('tip_count'),
                  recorded_commands=rec_info.get('command_count'),
                  inference_median_ms=round(float(np.median(inf)), 3),
                  exit_code=0 if success else 1)


def _fault_outcome(faults: backends.FaultRun, path: Path | None, setup: backends.BackendSetup,
                   pol: PolicyNode) -> dict:
    """An injected fault's verdict: detected, named, and the safe state (or the model's tip)."""
    fault = faults.fault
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
    return {**fr, 'recorded': rf, 'recording': str(path) if path else None,
            'emulator_alive': setup.emulator_alive, 'episode_reason': pol.ctl.done_reason,
            'steps': pol.ctl.steps, 'safe_state_ok': ok, 'exit_code': 0 if ok else 1}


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
