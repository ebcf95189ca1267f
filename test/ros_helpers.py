"""Shared utilities for tests that talk over DDS between real processes.

Import from a test module (pytest puts ``test/`` on ``sys.path``)::

    from ros_helpers import NodeProcess, TestNode, float_array, all_finite, ros_env
    # fixtures test_node, node_process, module_process: test/conftest.py

    def test_x(test_node, node_process):
        proc = node_process('origami_ros.nodes.sim_node', params={'rate_hz': 100})
        tips = test_node.collect(PoseStamped, '/tip_pose')
        assert test_node.spin_until(lambda: len(tips) > 0, 60), proc.output()

Fixtures: ``test_node`` (module-scoped :class:`TestNode`), ``node_process`` (factory, processes
stopped after the test), ``module_process`` (factory, processes live for the module). Prefer one
node start per module and generous first-message timeouts: on a busy machine (or after the
model's numba cache was invalidated) a node can take well over 10 s to come up.

Isolation: the fixtures put every test *module* on its own ``ROS_DOMAIN_ID`` (from the pid and
the module name, in 10..229; a module may set ``ROS_DOMAIN_ID = n`` to choose) with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``; :func:`ros_env`
builds the environment for node subprocesses, :func:`use_test_domain` applies the same to this
process before ``rclpy`` creates a context (done by :class:`TestNode`). Node subprocesses run the
working tree's code (``PYTHONPATH`` = repository root) with ``python -m <module>``, so the tests
need no install; :func:`console_script` finds an installed entry point instead.

* :class:`NodeProcess` starts a node (``--ros-args -p name:=value`` from a dict), logs its output
  to a file (no pipe can fill up and block it), and stops it with SIGINT (then SIGTERM/SIGKILL),
  returning the exit status; ``output()`` gives everything it printed.
* :class:`TestNode` is the test side: an rclpy node in its own context and executor with
  helpers to collect messages (:meth:`TestNode.collect`), publish, call services, set remote
  parameters and wait for the graph (:meth:`TestNode.wait_for_publisher`).
* :func:`spin_until` spins an executor until a predicate holds or a timeout passes.
* :func:`small_checkpoint` trains (once per machine and training-code version; cached under the
  temporary directory, guarded by a file lock so parallel sessions share it) the tiny checkpoint
  ``origami-train --task one_obstacle --design S4 --timesteps 4096 --n-envs 8 --n-steps 256``:
  about 30-60 s on the shared 2-core machine the first time, free afterwards.
  ``ORIGAMI_TEST_CHECKPOINT=<dir>`` uses that checkpoint instead. :func:`shipped_checkpoint` is
  ``checkpoints/one_obstacle/coopt`` when it is complete, else None; :func:`scripted_checkpoint`
  a copy of a checkpoint whose policy always returns one action.
* :class:`FakeArm` publishes ``/joint_states``, ``/vsj_stiffness``, ``/tip_pose`` (and
  ``/collision``) of a straight arm from a timer on a :class:`TestNode`, and acknowledges every
  ``/tendon_command`` in ``tendon_<k>_command`` like the simulator; it can be paused and reset:
  enough to drive ``policy_node`` without the simulator.
* :func:`read_bag` returns ``{topic: [(log_time_ns, msg), ...]}`` and the connections' types.
* :func:`check_commands_follow_applied` and :func:`check_arm_never_jumps`: the
  re-synchronisation rule, checked on collected ``/tendon_command`` and ``/joint_states``;
  :func:`logged_commands`: the commands a ``policy_node`` at log level debug says it published
  (also those sent before DDS matched its publisher with the test's subscription).

Keep tests lean: every node start costs ~1-2 s of CPU on a 2-core machine.
"""
from __future__ import annotations

import array
import ast
import bisect
import fcntl
import hashlib
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray

from origami_ros.nodes.common import QOS_DEFAULT

REPO = Path(__file__).resolve().parents[1]
PYTHON = sys.executable


def _pick_domain_id() -> int:
    """A domain id in 10..229 per process (and per calling test module via ``salt``)."""
    env = os.environ.get('ORIGAMI_TEST_DOMAIN_ID')
    if env:
        return int(env)
    return os.getpid() % 200 + 10


DOMAIN_ID = _pick_domain_id()


def domain_id_for(salt: str) -> int:
    """A domain id in 10..229 from this process id and ``salt`` (e.g. ``__name__``).

    Parallel test processes and test modules so do not share a domain.
    """
    h = int(hashlib.sha1(salt.encode()).hexdigest(), 16)
    return (os.getpid() + h) % 220 + 10


def ros_env(domain_id: int | None = None,
            extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a node subprocess.

    Isolated domain, localhost discovery, unbuffered output, the working tree on
    ``PYTHONPATH``, single-threaded BLAS/OpenMP/numba (2 shared cores).
    """
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(DOMAIN_ID if domain_id is None else domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.pop('ROS_LOCALHOST_ONLY', None)          # deprecated; conflicts with the above
    env['PYTHONUNBUFFERED'] = '1'
    env['RCUTILS_COLORIZED_OUTPUT'] = '0'
    env['RCUTILS_LOGGING_BUFFERED_STREAM'] = '0'   # log lines reach the log file at once
    env['RCUTILS_CONSOLE_OUTPUT_FORMAT'] = '[{severity}] [{name}]: {message}'
    env.setdefault('OMP_NUM_THREADS', '1')
    env.setdefault('NUMBA_NUM_THREADS', '1')
    pp = env.get('PYTHONPATH', '')
    env['PYTHONPATH'] = str(REPO) + (os.pathsep + pp if pp else '')
    if extra:
        env.update({k: str(v) for k, v in extra.items()})
    return env


def use_test_domain(domain_id: int | None = None) -> int:
    """Put this process on the test domain (call before ``rclpy`` creates a context)."""
    d = DOMAIN_ID if domain_id is None else domain_id
    os.environ['ROS_DOMAIN_ID'] = str(d)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_LOCALHOST_ONLY', None)
    return d


def ros_args(params: dict[str, Any] | None = None, remap: dict[str, str] | None = None,
             node_name: str | None = None, log_level: str | None = None) -> list[str]:
    """``--ros-args`` command-line for parameters (Python values, lists allowed) and remaps."""
    out: list[str] = []
    for k, v in (params or {}).items():
        out += ['-p', f'{k}:={_yaml_value(v)}']
    for k, v in (remap or {}).items():
        out += ['-r', f'{k}:={v}']
    if node_name:
        out += ['-r', f'__node:={node_name}']
    if log_level:
        out += ['--log-level', log_level]
    return ['--ros-args'] + out if out else []


def _yaml_value(v: Any) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, (list, tuple)):
        return '[' + ', '.join(_yaml_value(x) for x in v) + ']'
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ('.nan' if math.isnan(v) else
                                                  ('.inf' if v > 0 else '-.inf'))
    if isinstance(v, str):
        return v if v else "''"
    return str(v)


def console_script(name: str) -> str | None:
    """Path of an installed console script next to this Python, or None."""
    p = Path(PYTHON).parent / name
    return str(p) if p.exists() else None


class NodeProcess:
    """A node (or any command) running in a subprocess on the test domain.

    :param target: a module (``'origami_ros.nodes.sim_node'``, run with ``python -m``) or a full
        argv list.
    :param params: parameters passed as ``--ros-args -p k:=v``.
    :param args: extra argv (before ``--ros-args``).
    """

    def __init__(self, target, params: dict[str, Any] | None = None,
                 args: Sequence[str] = (), remap: dict[str, str] | None = None,
                 env: dict[str, str] | None = None, domain_id: int | None = None,
                 cwd: str | None = None, name: str | None = None,
                 log_level: str | None = None):
        if isinstance(target, str):
            argv = [PYTHON, '-m', target]
            self.name = name or target.rsplit('.', 1)[-1]
        else:
            argv = list(target)
            self.name = name or Path(argv[0]).name
        self.argv = argv + list(args) + ros_args(params, remap, log_level=log_level)
        self.env = ros_env(domain_id, env)
        self.cwd = cwd or str(REPO)
        self._log = tempfile.NamedTemporaryFile(prefix=f'{self.name}-', suffix='.log',
                                                delete=False)
        self.log_path = self._log.name
        self.proc: subprocess.Popen | None = None
        self.returncode: int | None = None

    def start(self) -> NodeProcess:
        self.proc = subprocess.Popen(self.argv, stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, env=self.env, cwd=self.cwd,
                                     start_new_session=True)
        return self

    __enter__ = start

    def __exit__(self, *exc):
        self.stop()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def output(self) -> str:
        """Everything the process printed so far (stdout and stderr)."""
        try:
            return Path(self.log_path).read_text(errors='replace')
        except FileNotFoundError:
            return ''

    def wait_for_output(self, pattern: str, timeout: float = 10.0,
                        executor=None) -> bool:
        """Wait until ``pattern`` (a substring) appears in the output.

        Spins ``executor`` (if given) meanwhile so the test node keeps receiving.
        """
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pattern in self.output():
                return True
            if not self.alive():
                return pattern in self.output()
            if executor is not None:
                executor.spin_once(timeout_sec=0.05)
            else:
                time.sleep(0.05)
        return False

    def send_signal(self, sig=signal.SIGINT) -> None:
        if self.alive():
            os.kill(self.proc.pid, sig)

    def wait(self, timeout: float = 10.0) -> int | None:
        try:
            self.returncode = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return None
        return self.returncode

    def stop(self, timeout: float = 10.0, sig=signal.SIGINT) -> int | None:
        """Stop gracefully (``sig``, default SIGINT like Ctrl-C), escalate to SIGTERM, SIGKILL.

        Returns the exit status of the process.
        """
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.send_signal(sig)
            if self.wait(timeout) is None:
                self.send_signal(signal.SIGTERM)
                if self.wait(3.0) is None:
                    self.proc.kill()
                    self.wait(3.0)
        self.returncode = self.proc.returncode
        try:
            self._log.close()
        except Exception:
            pass
        return self.returncode

    def __repr__(self):
        return f'NodeProcess({" ".join(self.argv[1:4])}..., pid={getattr(self.proc, "pid", None)})'


def spin_until(executor, predicate: Callable[[], bool], timeout: float = 10.0,
               step: float = 0.02) -> bool:
    """Spin ``executor`` until ``predicate()`` is true or ``timeout`` s pass.

    Returns True, or after the timeout the predicate's last value.
    """
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return bool(predicate())
        executor.spin_once(timeout_sec=step)


def spin_for(executor, duration: float, step: float = 0.02) -> None:
    """Spin ``executor`` for ``duration`` seconds."""
    deadline = time.monotonic() + duration
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=min(step, max(0.0, deadline - time.monotonic())))


def qos_history(depth: int = 1000):
    """Reliable, volatile QoS with a deep history.

    A test that checks *every* message of a topic subscribes with it, so that nothing is
    dropped while its executor is busy (the default depth 10 loses states of a 50 Hz topic
    within 0.2 s on a loaded machine).
    """
    return QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


class Collector:
    """Messages received on one topic, with their receive times (``time.monotonic``).

    Also kept per message (from the middleware's message info): ``sources``, the DDS source
    timestamp (ns, the publisher's system clock when it wrote the message; the same clock for
    every process of the machine, so messages of different topics can be ordered by when they
    were *published*, whatever order one executor delivers them in), and ``gids``, the
    publisher's id (a restarted node publishes with a new one).
    """

    def __init__(self, maxlen: int | None = None):
        self.msgs: deque = deque(maxlen=maxlen)
        self.times: deque = deque(maxlen=maxlen)
        self.sources: deque = deque(maxlen=maxlen)
        self.gids: deque = deque(maxlen=maxlen)

    def __call__(self, msg, info=None):
        self.msgs.append(msg)
        self.times.append(time.monotonic())
        info = info or {}
        self.sources.append(info.get('source_timestamp'))
        gid = info.get('publisher_gid')
        self.gids.append(None if not gid else bytes(gid.get('data', b'')))

    def with_info(self, msg, info) -> None:
        """The subscription callback (two arguments: rclpy then passes the message info)."""
        self(msg, info)

    def __len__(self):
        return len(self.msgs)

    def __iter__(self):
        return iter(list(self.msgs))

    @property
    def last(self):
        return self.msgs[-1] if self.msgs else None

    def clear(self):
        self.msgs.clear()
        self.times.clear()
        self.sources.clear()
        self.gids.clear()

    def since(self, t: float) -> list:
        """Messages received at or after monotonic time ``t``."""
        return [m for m, ti in zip(self.msgs, self.times) if ti >= t]


class TestNode:
    """The test side: an rclpy node in its own context on the test domain.

    Use as a context manager or via the :func:`test_node` fixture. ``self.node`` is the rclpy
    node, ``self.executor`` its executor.
    """

    __test__ = False  # not a pytest test class

    def __init__(self, name: str = 'test_node', domain_id: int | None = None):
        use_test_domain(domain_id)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=DOMAIN_ID if domain_id is None else domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self):
        try:
            self.executor.shutdown(timeout_sec=1.0)
        except Exception:
            pass
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # spinning ---------------------------------------------------------------------------
    def spin_until(self, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        return spin_until(self.executor, predicate, timeout)

    def spin_for(self, duration: float) -> None:
        spin_for(self.executor, duration)

    # topics -----------------------------------------------------------------------------
    def collect(self, msg_type, topic: str, qos=None, maxlen: int | None = None) -> Collector:
        """Subscribe ``topic`` and collect its messages (default QoS: reliable, volatile, 10)."""
        c = Collector(maxlen)
        c.subscription = self.node.create_subscription(msg_type, topic, c.with_info,
                                                       qos or QOS_DEFAULT)
        return c

    def publisher(self, msg_type, topic: str, qos=None):
        return self.node.create_publisher(msg_type, topic, qos or QOS_DEFAULT)

    def publish_when_matched(self, pub, msg, timeout: float = 5.0) -> bool:
        """Wait until ``pub`` has a subscriber, then publish ``msg``."""
        ok = self.spin_until(lambda: pub.get_subscription_count() > 0, timeout)
        pub.publish(msg)
        return ok

    def wait_for_publisher(self, topic: str, timeout: float = 15.0, count: int = 1) -> bool:
        return self.spin_until(lambda: self.node.count_publishers(topic) >= count, timeout)

    def wait_for_subscriber(self, topic: str, timeout: float = 15.0, count: int = 1) -> bool:
        return self.spin_until(lambda: self.node.count_subscribers(topic) >= count, timeout)

    def wait_for_message(self, collector: Collector, timeout: float = 10.0,
                         predicate: Callable[[Any], bool] | None = None,
                         after: float | None = None):
        """Wait for a message and return it (None on timeout).

        Optionally one satisfying ``predicate``, received after monotonic time ``after``.
        """
        found = []

        def check():
            msgs = collector.since(after) if after is not None else list(collector.msgs)
            for m in reversed(msgs):
                if predicate is None or predicate(m):
                    found.append(m)
                    return True
            return False
        return found[-1] if self.spin_until(check, timeout) else None

    # services / parameters -------------------------------------------------------------
    def call(self, srv_type, name: str, request=None, timeout: float = 10.0):
        """Call a service and return the response (None on timeout)."""
        cli = self.node.create_client(srv_type, name)
        try:
            if not cli.wait_for_service(timeout_sec=timeout):
                return None
            fut = cli.call_async(request if request is not None else srv_type.Request())
            self.spin_until(fut.done, timeout)
            return fut.result() if fut.done() else None
        finally:
            self.node.destroy_client(cli)

    def set_parameters(self, node_name: str, params: dict[str, Any], timeout: float = 10.0):
        """Set parameters of a remote node via its ``set_parameters`` service.

        Returns the list of ``SetParametersResult`` (None on timeout). Python ints stay
        INTEGER (to test coercion).
        """
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in params.items()]
        res = self.call(SetParameters, f'/{node_name.lstrip("/")}/set_parameters', req, timeout)
        return None if res is None else list(res.results)

    def get_parameters(self, node_name: str, names: Iterable[str], timeout: float = 10.0):
        """Values of remote parameters (Python values) or None on timeout."""
        names = list(names)
        req = GetParameters.Request(names=names)
        res = self.call(GetParameters, f'/{node_name.lstrip("/")}/get_parameters', req, timeout)
        if res is None:
            return None
        return {n: parameter_value_to_python(v) for n, v in zip(names, res.values)}


def float_array(values) -> Any:
    """A ``std_msgs/Float64MultiArray`` with ``values``."""
    m = Float64MultiArray()
    m.data = [float(v) for v in values]
    return m


def all_finite(msg) -> bool:
    """True if no float in ``msg`` (recursively: nested messages, arrays) is NaN or infinite."""
    def walk(x) -> bool:
        if isinstance(x, float):
            return math.isfinite(x)
        if isinstance(x, (list, tuple, array.array)):
            return all(walk(v) for v in x)
        if hasattr(x, 'get_fields_and_field_types'):
            return all(walk(getattr(x, f)) for f in x.get_fields_and_field_types())
        if isinstance(x, np.ndarray):
            return bool(np.isfinite(x).all()) if x.dtype.kind == 'f' else True
        return True
    return walk(msg)


# ------------------------------------------------------------------------------------------
# fixtures
# ------------------------------------------------------------------------------------------

def module_domain_id(request) -> int:
    """The domain id of the requesting test module.

    Its ``ROS_DOMAIN_ID`` attribute if it sets one, else :func:`domain_id_for` its name.
    """
    mod = request.module
    return int(getattr(mod, 'ROS_DOMAIN_ID', None) or domain_id_for(mod.__name__))


# ------------------------------------------------------------------------------------------
# checkpoints, a fake arm, recordings, the re-synchronisation checks
# ------------------------------------------------------------------------------------------

# The cache key: the training command and what decides whether a checkpoint still loads and fits
# the arm (format, tasks/observation). Not the trainer's code: a checkpoint trained by an older
# trainer is as good a test input, and others edit that code all the time.
_TRAIN_INPUTS = ['origami_ros/coopt/checkpoint.py', 'config/tasks.yaml']
TRAIN_ARGS = ['--task', 'one_obstacle', '--design', 'S4', '--timesteps', '4096', '--n-envs', '8',
              '--n-steps', '256', '--no-progress']


def _train_key() -> str:
    h = hashlib.sha1(' '.join(TRAIN_ARGS).encode())
    for rel in _TRAIN_INPUTS:
        p = REPO / rel
        files = sorted(p.rglob('*.py')) if p.is_dir() else [p]
        for f in files:
            if f.is_file():
                h.update(str(f.relative_to(REPO)).encode())
                h.update(f.read_bytes())
    return h.hexdigest()[:16]


def small_checkpoint() -> Path:
    """Path of the small test checkpoint (trained on first use, then cached)."""
    env = os.environ.get('ORIGAMI_TEST_CHECKPOINT')
    if env:
        return Path(env)
    from origami_ros.coopt.checkpoint import is_complete  # noqa: PLC0415 - lazy: torch
    base = Path(tempfile.gettempdir()) / f'origami_ros_test_ckpt_{_train_key()}'
    out = base / 'one_obstacle_S4'
    if is_complete(out):
        return out
    base.mkdir(parents=True, exist_ok=True)
    with open(base.parent / (base.name + '.lock'), 'w') as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not is_complete(out):
            env = dict(os.environ, OMP_NUM_THREADS='1', PYTHONPATH=str(REPO))
            r = subprocess.run([PYTHON, '-m', 'origami_ros.cli.train', *TRAIN_ARGS, '--out',
                                str(out)], cwd=str(REPO), env=env, capture_output=True,
                               text=True, timeout=600)
            if r.returncode != 0 or not is_complete(out):
                raise RuntimeError(f'training the test checkpoint failed ({r.returncode}):\n'
                                   f'{r.stdout[-2000:]}\n{r.stderr[-4000:]}')
    return out


def shipped_checkpoint() -> Path | None:
    from origami_ros.coopt.checkpoint import is_complete  # noqa: PLC0415 - lazy: torch
    p = REPO / 'checkpoints' / 'one_obstacle' / 'coopt'
    return p if is_complete(p) else None


class FakeArm:
    """Publishes a straight arm's state at ``rate_hz`` from a timer on ``tn`` (a TestNode)."""

    def __init__(self, tn, n_modules: int = 5, rate_hz: float = 50.0, stiffness: float = 1.0,
                 frame_id: str = 'base_link', ns: str = ''):
        self.tn, self.n = tn, n_modules
        self.running = True
        self.count = 0
        self._JointState, self._PoseStamped = JointState, PoseStamped
        self._Float, self._Bool = Float64MultiArray, Bool
        self.pub_js = tn.publisher(JointState, f'{ns}/joint_states')
        self.pub_s = tn.publisher(Float64MultiArray, f'{ns}/vsj_stiffness')
        self.pub_tip = tn.publisher(PoseStamped, f'{ns}/tip_pose')
        self.pub_coll = tn.publisher(Bool, f'{ns}/collision')
        self.applied = [0.0, 0.0, 0.0]
        self.sub_cmd = tn.node.create_subscription(Float64MultiArray, f'{ns}/tendon_command',
                                                   self._on_command, 10)
        self.stiffness = [float(stiffness)] * (3 * n_modules)
        self.tip_z = (37.5 * n_modules + 1.5) * 1e-3
        self.collision = False
        self.frame_id = frame_id
        self.timer = tn.node.create_timer(1.0 / rate_hz, self._tick)

    def _on_command(self, msg):
        if self.running:
            self.applied = [float(v) for v in msg.data]

    def reset(self):
        """Like sim_node's reset: the applied command jumps to 0."""
        self.applied = [0.0, 0.0, 0.0]

    def _tick(self):
        if not self.running:
            return
        now = self.tn.node.get_clock().now().to_msg()
        js = self._JointState()
        js.header.stamp, js.header.frame_id = now, self.frame_id
        js.name = [f'tendon_{k}' for k in (1, 2, 3)] + [
            f'vsj_{j}_{k}' for j in range(1, self.n + 1) for k in (1, 2, 3)] + [
            f'tendon_{k}_command' for k in (1, 2, 3)]
        js.position = [0.0] * (3 + 3 * self.n) + list(self.applied)
        js.effort = [0.0] * (6 + 3 * self.n)
        self.pub_js.publish(js)
        self.pub_s.publish(self._Float(data=self.stiffness))
        tip = self._PoseStamped()
        tip.header.stamp, tip.header.frame_id = now, self.frame_id
        tip.pose.position.z = self.tip_z
        tip.pose.orientation.w = 1.0
        self.pub_tip.publish(tip)
        self.pub_coll.publish(self._Bool(data=self.collision))
        self.count += 1

    def close(self):
        self.tn.node.destroy_timer(self.timer)
        self.tn.node.destroy_subscription(self.sub_cmd)


def read_bag(path) -> tuple[dict[str, list[tuple]], dict[str, str], dict[str, int]]:
    """An MCAP file, read and deserialized with ``rosbags``.

    Returns:
        ``(messages {topic: [(log_ns, msg)]}, types {topic: type}, counts {topic: n})``.
    """
    msgs: dict[str, list[tuple]] = {}
    with AnyReader([Path(path)]) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        counts = {c.topic: int(c.msgcount) for c in r.connections}
        for c, t, raw in r.messages():
            msgs.setdefault(c.topic, []).append((t, r.deserialize(raw, c.msgtype)))
    return msgs, types, counts


def wait_for_file(pattern_dir: Path, glob: str, timeout: float = 10.0) -> list[Path]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = sorted(Path(pattern_dir).glob(glob))
        if found:
            return found
        time.sleep(0.05)
    return []


def scripted_checkpoint(src, dst, action) -> Path:
    """A copy of checkpoint ``src`` at ``dst`` whose policy always returns ``action``.

    The action head's weights zeroed, its bias set: a real checkpoint directory, loaded by the
    real code, with a known command sequence ``D_k = clip(k * 5 mm * action)``.
    """
    import torch  # noqa: PLC0415 - lazy: torch and SB3 only for a scripted checkpoint
    from stable_baselines3 import PPO  # noqa: PLC0415
    src, dst = Path(src), Path(dst)
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns('tensorboard'))
    model = PPO.load(str(dst / 'policy.zip'), device='cpu')
    net = model.policy.action_net
    with torch.no_grad():
        net.weight.zero_()
        net.bias.copy_(torch.as_tensor(np.asarray(action, dtype=np.float32)))
    model.save(str(dst / 'policy.zip'))
    return dst


def applied_mm(js) -> list[float]:
    """``tendon_<k>_command`` (mm) of a JointState: the command the arm applies."""
    idx = {n: i for i, n in enumerate(js.name)}
    return [js.position[idx[f'tendon_{k}_command']] * 1e3 for k in (1, 2, 3)]


_LOGGED_COMMAND = re.compile(r'tendon_command #(\d+): (\[[^\]]*\]) m')


def logged_commands(output: str) -> list[list[float]]:
    """The commands a ``policy_node`` logged at level debug, in the order it published them.

    ``policy_node`` started with ``log_level='policy_node:=debug'`` logs every
    ``tendon_command`` it publishes as ``tendon_command #<n>: [<m>, <m>, <m>] m`` (exact float
    reprs): what it sent, whether or not a subscriber had matched its publisher yet.

    Args:
        output: the node's output (:meth:`NodeProcess.output`).

    Returns:
        The commands (m), numbered 1, 2, ... without a gap.

    Raises:
        AssertionError: the numbers do not run 1, 2, ... (a line lost or out of order).
    """
    found = [(int(k), ast.literal_eval(v)) for k, v in _LOGGED_COMMAND.findall(output)]
    assert [k for k, _ in found] == list(range(1, len(found) + 1)), \
        f'policy_node\'s logged command numbers are not 1, 2, ...: {[k for k, _ in found][:20]}'
    return [[float(x) for x in v] for _, v in found]


def check_commands_follow_applied(cmds, joints, t0: float, step_mm: float = 5.0,
                                  window_s: float = 0.6) -> int:
    """Assert that every ``/tendon_command`` is within ``step_mm`` of a recent applied command.

    Every command received since ``t0``, per tendon, against an applied command the arm had
    published shortly before it.

    Messages are ordered by when they were *published* (DDS source timestamps, one clock on one
    machine), not by when the test's one executor happened to deliver them, and both collectors
    must subscribe with :func:`ros_helpers.qos_history` so that none is lost. The reference of a
    command published at ``t`` is the applied command (``tendon_<k>_command``) of the latest
    ``/joint_states`` published before ``t``, or the different applied command before that one
    (a state still in flight to the policy when it sent the command, e.g. the arm's state before
    a ``/reset``), each only if published at most ``window_s`` before ``t``: the policy holds
    when its inputs are older than its ``input_timeout`` (0.5 s), so a command without a recent
    state (say, a held command sent to a restarted simulator before its first state) fails.

    The collection of states must begin before the first checked command: DDS matches each
    subscription with each publisher on its own, and under load the test's ``/joint_states``
    subscription can match the simulator seconds after its ``/tendon_command`` subscription
    matched the policy (seen in clean-clone runs: commands of 110 and 125 mm with no state
    collected before them). Such a command cannot be judged, and is reported as that (a test set-up
    error: collect states before the commanding node starts, or check from later), not as a
    command sent without a state.

    Args:
        cmds: a ``Collector`` of ``/tendon_command`` (Float64MultiArray, m).
        joints: a ``Collector`` of ``/joint_states`` that received states published before the
            first command checked (see above).
        t0: monotonic receive time; earlier commands are not checked.
        step_mm: the step limit, mm.
        window_s: how old (s) a reference state may be when the command is published.

    Returns:
        The number of commands checked.
    """
    states = sorted((ts, np.asarray(applied_mm(m))) for m, ts in zip(joints.msgs, joints.sources))
    assert all(ts for ts, _ in states), 'no DDS source timestamps on /joint_states'
    ts_js = [ts for ts, _ in states]
    prev = [-1] * len(states)        # index of the latest earlier state with another command
    for i in range(1, len(states)):
        differs = np.any(np.abs(states[i - 1][1] - states[i][1]) > 1e-9)
        prev[i] = i - 1 if differs else prev[i - 1]
    window = window_s * 1e9
    n = 0
    for m, t, tc in zip(cmds.msgs, cmds.times, cmds.sources):
        if t < t0:
            continue
        assert tc, 'no DDS source timestamp on /tendon_command'
        cmd = np.asarray(m.data) * 1e3
        i = bisect.bisect_left(ts_js, tc) - 1
        assert i >= 0, \
            (f'cannot judge command {np.round(cmd, 3).tolist()} mm: it was published before '
             f'the first /joint_states collected ('
             f'{"none collected" if not ts_js else f"{(ts_js[0] - tc) * 1e-9:.3f} s later"}); '
             f'the test\'s /joint_states subscription matched late: collect states before the '
             f'commanding node starts')
        assert tc - ts_js[i] <= window, \
            (f'command {np.round(cmd, 3).tolist()} mm published without a /joint_states in the '
             f'{window_s} s before it (latest: {(tc - ts_js[i]) * 1e-9:.3f} s earlier)')
        refs = [states[i][1]]
        if prev[i] >= 0 and tc - ts_js[prev[i]] <= window:
            refs.append(states[prev[i]][1])
        assert any(np.all(np.abs(cmd - a) <= step_mm + 1e-6) for a in refs), \
            (f'command {np.round(cmd, 3).tolist()} mm is more than {step_mm} mm from the applied '
             f'command(s) {[np.round(a, 3).tolist() for a in refs]} mm published before it')
        n += 1
    return n


def check_arm_never_jumps(joints, t0: float, step_mm: float = 5.0) -> int:
    """Assert that the arm's applied command never jumped by more than ``step_mm``.

    Per tendon, from one ``/joint_states`` to the next of the same publisher (one simulator
    process), except to 0 (its ``/reset``).

    What the arm did, as opposed to what was sent (:func:`check_commands_follow_applied`); with
    ``sim_node``'s ``max_command_step`` it is the arm's own guard that holds it.

    Args:
        joints: a ``Collector`` of ``/joint_states`` (with :func:`ros_helpers.qos_history`).
        t0: monotonic receive time; earlier states are not checked.
        step_mm: the step limit, mm.

    Returns:
        The number of changes of the applied command checked.
    """
    last: dict = {}
    n = 0
    by_source = sorted(zip(joints.sources, joints.msgs, joints.times, joints.gids),
                       key=lambda x: x[0])
    for _, m, t, gid in by_source:
        a = np.asarray(applied_mm(m))
        b = last.get(gid)
        last[gid] = a
        if b is None or t < t0 or np.all(np.abs(a - b) <= 1e-9):
            continue
        n += 1
        assert np.all(a == 0.0) or np.all(np.abs(a - b) <= step_mm + 1e-6), \
            (f'the arm jumped from {np.round(b, 3).tolist()} mm to {np.round(a, 3).tolist()} mm '
             f'from one /joint_states to the next')
    return n
