"""``origami-calibrate record``: an excitation plan through the ROS graph, into one MCAP file.

The arm node is the backend's (:func:`origami_ros.cli.backends.prepare`, as ``origami-bringup
--backend``): ``sim`` ``sim_node`` running the arm file (its physics and its sensors);
``emulated`` ``hardware_node`` on the ``device_emulators`` process (which runs the arm file; the
hardware node estimates with the same file); ``hardware`` ``hardware_node`` on the ports given,
with the arm file given (both required: nothing is opened otherwise). ``episode_recorder``
records its topics plus ``calibration_step``, ``diagnostics`` and the arm contract's topics, and
a small runner node publishes what the plan says: ``vsj_heater_setpoints`` (re-sent every
second, as a heater controller would), ``tendon_command`` (m, the motors' frame: the plan's
commands as they are, so that the fit finds the arm's offsets) and ``calibration_step``
(std_msgs/Int32MultiArray ``[episode, step, heldout, open]``, opening and closing each
measurement window). A command's dwell starts once the arm reports applying it
(``tendon_k_command`` of ``/joint_states`` within ``ACK_TOL_MM``; a real or emulated arm answers
later than the simulator, by a second and more on a loaded machine), or after ``ACK_TIMEOUT_S``
(counted as ``unacknowledged`` in the result and ``recording.yaml``). The nodes run in one
process on one executor, like ``origami-bringup``; the hardware node's devices run in its own
thread, and nothing is commanded before its tendons are homed.

``time_scale`` k > 1 (``sim`` and ``emulated``): the simulated arm's ``tau`` (the emulated
heaters' time constant) is divided by k (the arm file is copied to ``sim_arm.yaml`` with that
change) and so is every heating wait; the commands' dwells are unchanged. ``recording.yaml``
says so, and the fit multiplies the recorded times by k, so the fitted ``tau`` is the arm's (an
exact change of time variable for a first-order lag).
"""
from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import yaml

from origami_ros.calibration.arm_file import ArmFile
from origami_ros.calibration.plan import Plan
from origami_ros.units import MM

EXTRA_TOPICS = ['calibration_step', 'diagnostics']
EXTRA_TYPES = ['calibration_step=std_msgs/msg/Int32MultiArray']
ACK_TOL_MM = 0.05     # an encoder count is ~0.015 mm (config/hardware.yaml)
ACK_TIMEOUT_S = 5.0
DRAIN_TIMEOUT_S = 60.0

Log = Callable[[str], None]


def _recorder_parameters(params: dict, out: Path, n: int) -> dict:
    """The recorder's parameters: its topics, the plan's own and ``EXTRA_TYPES``."""
    from origami_ros.cli import backends  # noqa: PLC0415

    rec_p = params['episode_recorder']
    topics = list(rec_p.get('topics') or []) or None
    if topics is None:
        from origami_ros.node_support.parameter_schema import load_schema  # noqa: PLC0415
        topics = list(load_schema('episode_recorder').defs['topics'].default)
    rec_p.update(output_dir=str(out), auto_start=True, n_modules=n, task='', scene=False,
                 file_prefix='calibration', episode_done_topic='',
                 topics=backends.recorder_topics(
                     topics + [t for t in EXTRA_TOPICS if t not in topics]),
                 topic_types=EXTRA_TYPES)
    return rec_p


def _prepare(plan: Plan, arm: ArmFile, out: Path, time_scale: float, seed: int,
             rate_hz: float, backend: str, ns: str, log: Log, ports: dict) -> tuple:
    """The files, the nodes' parameters and the backend: ``(params, recorder's, setup)``."""
    from origami_ros.cli import backends  # noqa: PLC0415
    from origami_ros.cli.bringup import bringup_settings, node_parameters  # noqa: PLC0415

    plan.save(out / 'plan.yaml')
    th = arm.thermal_params()
    sim_arm = arm if time_scale == 1.0 else replace(
        arm, thermal={**dict(arm.thermal), 'tau': th.tau / time_scale})
    sim_arm.save(out / 'sim_arm.yaml')
    n = arm.n_modules
    params = node_parameters(overrides=False)
    params['sim_node'].update(n_modules=n, arm_config=str(out / 'sim_arm.yaml'),
                              noise_seed=int(seed), task='', marker_rate_hz=0.0,
                              rate_hz=float(rate_hz))
    settings = dict(bringup_settings())
    # the emulated heaters' time constant: the arm's (divided by the time scale)
    settings['emulated'] = {**(settings.get('emulated') or {}),
                            'tau': float(th.tau / time_scale)}
    setup = backends.prepare(backend, params, str(out), ns, settings,
                             arm_config=str(out / 'sim_arm.yaml') if backend != 'hardware'
                             else ports['arm_path'], servo_port=ports['servo_port'],
                             heater_port=ports['heater_port'], log=log)
    if setup.error:
        return params, None, setup
    return params, _recorder_parameters(params, out, n), setup


class _Runner:
    """The runner node and the executor of the arm node, the recorder and the runner.

    Publishes the plan's ``tendon_command``, ``vsj_heater_setpoints`` (re-sent every second)
    and ``calibration_step``; reads the applied command from ``joint_states``.
    """

    def __init__(self, nodes: list, sim: object, ns: str, deadline: float,
                 ambient: float, n: int) -> None:
        import rclpy  # noqa: PLC0415
        from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415
        from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: PLC0415
        from sensor_msgs.msg import JointState  # noqa: PLC0415
        from std_msgs.msg import Float64MultiArray, Int32MultiArray  # noqa: PLC0415

        from origami_ros.control.joint_state import parse_applied_command  # noqa: PLC0415
        from origami_ros.nodes.common import QOS_DEFAULT  # noqa: PLC0415

        self._parse_applied = parse_applied_command
        self.Float64MultiArray, self.Int32MultiArray = Float64MultiArray, Int32MultiArray
        self.sim, self.deadline = sim, deadline
        runner = rclpy.create_node('calibration_runner', namespace=ns or None)
        nodes.append(runner)
        self.pub_cmd = runner.create_publisher(Float64MultiArray, 'tendon_command', QOS_DEFAULT)
        self.pub_sp = runner.create_publisher(Float64MultiArray, 'vsj_heater_setpoints',
                                              QOS_DEFAULT)
        self.pub_step = runner.create_publisher(Int32MultiArray, 'calibration_step',
                                                QOS_DEFAULT)
        self.applied: list | None = None
        # depth 1: the latest state, not a backlog (the executor serves many subscriptions)
        runner.create_subscription(JointState, 'joint_states', self._on_js,
                                   QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE))
        self.ex = SingleThreadedExecutor()
        for nd in nodes:
            self.ex.add_node(nd)
        self.sp = [float(ambient)] * (3 * n)
        self.last_sp = -1e9

    def _on_js(self, msg: object) -> None:
        try:
            self.applied = self._parse_applied(msg.name, msg.position) / MM
        except ValueError:
            pass

    def set_setpoints(self, sp: list[float]) -> None:
        """Heat to ``sp`` (°C), sent at the next spin."""
        self.sp = sp
        self.last_sp = -1e9

    def command(self, D_mm: Sequence[float]) -> None:
        """Publish a tendon command (mm; sent in m)."""
        self.pub_cmd.publish(self.Float64MultiArray(data=[float(x) * MM for x in D_mm]))

    def step(self, e: int, i: int, heldout: bool, opened: bool) -> None:
        """Open or close the measurement window of episode ``e``'s step ``i``."""
        self.pub_step.publish(self.Int32MultiArray(data=[e, i, int(heldout), int(opened)]))

    def spin_for(self, seconds: float) -> None:
        """Spin ``seconds``, re-sending the setpoints every second (TimeoutError past the end)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if time.monotonic() > self.deadline:
                raise TimeoutError
            if time.monotonic() - self.last_sp >= 1.0:
                self.pub_sp.publish(self.Float64MultiArray(data=self.sp))
                self.last_sp = time.monotonic()
            self.ex.spin_once(timeout_sec=min(0.01, max(end - time.monotonic(), 0.0)))

    def wait_applied(self, D: Sequence[float]) -> bool:
        """Spin until the arm reports applying ``D`` (mm), at most ACK_TIMEOUT_S."""
        end = time.monotonic() + ACK_TIMEOUT_S
        self.applied = None
        while time.monotonic() < end:
            a = self.applied
            if a is not None and max(abs(float(x) - float(y)) for x, y in zip(a, D)) \
                    <= ACK_TOL_MM:
                return True
            self.spin_for(0.005)
        return False

    def wait_subscribed(self) -> bool:
        """Spin until the runner's and the arm's topics have their subscribers (30 s)."""
        sim = self.sim
        end = time.monotonic() + 30.0
        while time.monotonic() < end:
            if all(p.get_subscription_count() > 0
                   for p in (self.pub_cmd, self.pub_sp, self.pub_step)) \
                    and sim.pub_tip.get_subscription_count() > 0 \
                    and sim.pub_js.get_subscription_count() > 0 \
                    and sim.pub_temp.get_subscription_count() > 0:
                return True
            self.ex.spin_once(timeout_sec=0.05)
        return False

    def wait_homed(self, home_timeout: float) -> str | None:
        """Spin until the hardware node has homed and published; else why not."""
        sim = self.sim
        end = time.monotonic() + home_timeout
        while not (sim.arm.homed and sim.published > 0):
            if sim.arm.homing.failed or sim.arm.supervisor.faulted or time.monotonic() > end:
                return (sim.arm.homing.error if sim.arm.homing.failed else
                        sim.arm.supervisor.summary() if sim.arm.supervisor.faulted else
                        f'not homed within {home_timeout:g} s')
            self.ex.spin_once(timeout_sec=0.05)
        return None

    def run(self, plan: Plan, time_scale: float, log: Log) -> tuple[int, int]:
        """The plan's episodes: heat, then each command's dwell; ``(windows, unacknowledged)``."""
        windows = unacked = 0
        log(f'plan {plan.name}: {len(plan.episodes)} episodes, {plan.n_windows} windows, '
            f'{plan.duration_s / 60:.1f} min of arm time at time scale {time_scale:g}')
        for e, ep in enumerate(plan.episodes):
            self.set_setpoints([float(x) for x in ep.setpoints])
            self.command([0.0, 0.0, 0.0])
            log(f'episode {e + 1}/{len(plan.episodes)} {ep.name}: heating {ep.heat_s:g} s '
                f'(/{time_scale:g}), {len(ep.commands)} commands')
            self.spin_for(ep.heat_s / time_scale)
            for i, D in enumerate(ep.commands):
                self.command(D)
                unacked += not self.wait_applied(D)
                self.spin_for(plan.dwell_s - plan.window_s)
                self.step(e, i, ep.heldout, True)
                self.spin_for(plan.window_s)
                self.step(e, i, ep.heldout, False)
                windows += 1
        return windows, unacked

    def drain(self, rec: object, log: Log) -> None:
        """Spin until the recorder has the arm's states up to now (at most DRAIN_TIMEOUT_S).

        The recorder may lag a fast arm node (a device thread's publications) by seconds on a
        loaded machine: its backlog of states must be in the file before the episode closes.
        """
        t_end, drain_end = time.time_ns(), time.monotonic() + DRAIN_TIMEOUT_S

        def drained() -> bool:
            last = {t.rsplit('/', 1)[-1]: v for t, v in rec.last_publish_ns.items()}
            return all(last.get(t, 0) >= t_end for t in ('tip_pose', 'joint_states',
                                                         'vsj_temperature'))
        while not drained() and time.monotonic() < drain_end:
            self.ex.spin_once(timeout_sec=0.01)
        if not drained():
            log(f'the recorder had not caught up with the arm {DRAIN_TIMEOUT_S:g} s after the '
                f'plan: the last windows may have no states (they are skipped by the fit)')


def _record(runner: _Runner, rec: object, plan: Plan, arm: ArmFile, out: Path,
            time_scale: float, backend: str, arm_name: str, home_timeout: float, log: Log,
            result: dict) -> dict:
    """Run the plan on the started nodes and write ``recording.yaml``; the result."""
    from std_srvs.srv import Trigger  # noqa: PLC0415

    sim = runner.sim
    if not runner.wait_subscribed():
        result.update(exit_code=3, error='the recorder did not subscribe within 30 s')
        return result
    if arm_name == 'hardware_node':      # nothing is commanded before the tendons are homed
        why = runner.wait_homed(home_timeout)
        if why is not None:
            result.update(exit_code=3, error=f'hardware_node: {why}')
            return result
        log('hardware_node homed; recording')
    sim._on_reset(Trigger.Request(), Trigger.Response())
    runner.last_sp = -1e9
    runner.spin_for(0.5)
    windows, unacked = runner.run(plan, time_scale, log)
    th = arm.thermal_params()
    runner.command([0.0, 0.0, 0.0])
    runner.set_setpoints([float(th.ambient)] * (3 * arm.n_modules))
    runner.spin_for(0.3)
    runner.drain(rec, log)
    path = rec.stop_episode('calibration plan done')
    files = [Path(p).name for p in rec.finished] or ([Path(path).name] if path else [])
    info = {'plan': plan.name, 'arm': arm.name, 'backend': backend, 'n_modules': arm.n_modules,
            'time_scale': float(time_scale), 'ambient': float(th.ambient),
            'files': files, 'windows': windows, 'unacknowledged': int(unacked),
            'refused_commands': int(getattr(sim, 'refused_commands', 0)),
            'faults': json.loads(sim.fault_report()) if hasattr(sim, 'fault_report')
            else []}
    (out / 'recording.yaml').write_text(yaml.safe_dump(info, sort_keys=False))
    result.update(exit_code=0 if files else 1, recording=str(out), files=files,
                  windows=windows, refused_commands=info['refused_commands'],
                  unacknowledged=int(unacked))
    return result


def _start_nodes(nodes: list, ns: str, arm_name: str, arm_params: dict,
                 rec_p: dict) -> tuple:
    """The arm node and the recorder, appended to ``nodes`` as they start: ``(arm, recorder)``.

    Raises:
        StartupError: a node refused its parameters.
    """
    from origami_ros.nodes import node_class  # noqa: PLC0415
    from origami_ros.nodes.common import param_overrides  # noqa: PLC0415

    sim = node_class(arm_name)(namespace=ns or None,
                               parameter_overrides=param_overrides(arm_params))
    nodes.append(sim)
    rec = node_class('episode_recorder')(
        namespace=ns or None, parameter_overrides=param_overrides(rec_p))
    nodes.append(rec)
    return sim, rec


def _close(nodes: list, setup: object, log: Log) -> None:
    """Destroy the nodes (last first), shut rclpy down, close the backend."""
    import rclpy  # noqa: PLC0415

    for nd in reversed(nodes):
        try:
            nd.destroy_node()
        except Exception as exc:  # pragma: no cover
            log(f'destroying {nd.get_name()} failed: {exc}')
    rclpy.try_shutdown()
    setup.close()


def record_plan(plan: Plan, arm: ArmFile, out: str | Path, time_scale: float = 1.0,
                timeout: float = 3600.0, namespace: str = '', seed: int = 0, rate_hz: float = 20.0,
                log: Log | None = None, backend: str = 'sim', servo_port: str | None = None,
                heater_port: str | None = None, arm_path: str | None = None,
                home_timeout: float = 120.0) -> dict:
    """Run ``plan`` on ``arm`` through ``backend`` and record it (module docstring).

    Args:
        plan: the excitation plan.
        arm: the arm file (the simulated / emulated arm; hardware: the host's estimate).
        out: the recording directory (created).
        time_scale: heating runs this many times faster (sim, emulated; module docstring).
        timeout: s for the whole run.
        namespace: the nodes' namespace ('' or ``/arm1``).
        seed: the simulated sensors' noise seed.
        rate_hz: the arm node's rate.
        log: progress lines (default: stderr).
        servo_port: ``hardware``: the Dynamixel bus.
        heater_port: ``hardware``: the heater board.
        arm_path: ``hardware``: the arm file's path (the hardware node reads it).
        backend: ``sim``, ``emulated`` or ``hardware`` (``servo_port``, ``heater_port`` and
            ``arm_path``, the arm file ``arm`` was read from, required; ``time_scale`` 1).
        home_timeout: s for the hardware node's homing (``emulated``, ``hardware``).

    Returns:
        ``{'exit_code', 'recording', 'files', 'windows', 'wall_s', ...}`` (0: recorded; 2 bad
        input or an arm node that refused to start; 3 a timeout).
    """
    import rclpy  # noqa: PLC0415
    from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415

    from origami_ros.model.warmup import warm  # noqa: PLC0415
    from origami_ros.nodes.common import StartupError  # noqa: PLC0415

    log = log or (lambda s: print(f'[calibrate] {s}', file=sys.stderr, flush=True))
    if not time_scale >= 1.0:
        return {'exit_code': 2, 'error': f'--time-scale must be >= 1, got {time_scale}'}
    if backend == 'hardware' and time_scale != 1.0:
        return {'exit_code': 2, 'error': '--time-scale applies to sim and emulated only (a real '
                                         'arm heats in its own time)'}
    out = Path(out).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    ns = '/' + namespace.strip('/') if namespace.strip('/') else ''
    params, rec_p, setup = _prepare(plan, arm, out, time_scale, seed, rate_hz, backend, ns, log,
                                    {'servo_port': servo_port, 'heater_port': heater_port,
                                     'arm_path': arm_path})
    if setup.error:
        return {'exit_code': 2, 'error': setup.error, 'backend': backend}
    arm_name = setup.arm_name
    try:
        warm(arm.n_modules, log=log)
        rclpy.init(args=['origami-calibrate'], signal_handler_options=SignalHandlerOptions.NO)
    except BaseException:
        setup.close()
        raise
    nodes = []
    result: dict = {'plan': plan.name, 'arm': arm.name, 'backend': backend,
                    'time_scale': time_scale}
    try:
        try:
            sim, rec = _start_nodes(nodes, ns, arm_name, params[arm_name], rec_p)
        except StartupError as e:
            result.update(exit_code=2, error=str(e))
            return result
        runner = _Runner(nodes, sim, ns, t_start + timeout, arm.thermal_params().ambient,
                         arm.n_modules)
        return _record(runner, rec, plan, arm, out, time_scale, backend, arm_name,
                       home_timeout, log, result)
    except TimeoutError:
        result.update(exit_code=3, error=f'timeout after {timeout:g} s')
        return result
    except KeyboardInterrupt:
        result.update(exit_code=130, error='interrupted')
        return result
    finally:
        result['wall_s'] = round(time.monotonic() - t_start, 2)
        _close(nodes, setup, log)
