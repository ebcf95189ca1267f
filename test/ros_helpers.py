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

Keep tests lean: every node start costs ~1-2 s of CPU on a 2-core machine.
"""
from __future__ import annotations

import hashlib
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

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
    """A domain id in 10..229 derived from this process id and ``salt`` (e.g. ``__name__``), so
    parallel test processes and test modules do not share a domain.
    """
    h = int(hashlib.sha1(salt.encode()).hexdigest(), 16)
    return (os.getpid() + h) % 220 + 10


def ros_env(domain_id: int | None = None,
            extra: dict[str, str] | None = None) -> dict[str, str]:
    """Environment for a node subprocess: isolated domain, localhost discovery, unbuffered output,
    the working tree on ``PYTHONPATH``, single-threaded BLAS/OpenMP/numba (2 shared cores).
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
        """Wait until ``pattern`` (a substring) appears in the output; spins ``executor`` (if
        given) meanwhile so the test node keeps receiving.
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
        """Stop gracefully (``sig``, default SIGINT like Ctrl-C), escalate to SIGTERM then
        SIGKILL. Returns the exit status of the process.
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
    """Spin ``executor`` until ``predicate()`` is true (returns True) or ``timeout`` s pass
    (returns the predicate's last value).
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
    """Reliable, volatile QoS with a deep history: a test that checks *every* message of a
    topic subscribes with it, so that nothing is dropped while its executor is busy (the
    default depth 10 loses states of a 50 Hz topic within 0.2 s on a loaded machine).
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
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
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        use_test_domain(domain_id)
        self.context = Context()
        rclpy.init(context=self.context, domain_id=DOMAIN_ID if domain_id is None else domain_id)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self):
        import rclpy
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
        from origami_ros.nodes.common import QOS_DEFAULT
        c = Collector(maxlen)
        c.subscription = self.node.create_subscription(msg_type, topic, c.with_info,
                                                       qos or QOS_DEFAULT)
        return c

    def publisher(self, msg_type, topic: str, qos=None):
        from origami_ros.nodes.common import QOS_DEFAULT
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
        """Wait for a message (optionally one satisfying ``predicate``, received after monotonic
        time ``after``); return it or None.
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
        """Set parameters of a remote node via its ``set_parameters`` service; returns the list of
        ``SetParametersResult`` (None on timeout). Python ints stay INTEGER (to test coercion).
        """
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in params.items()]
        res = self.call(SetParameters, f'/{node_name.lstrip("/")}/set_parameters', req, timeout)
        return None if res is None else list(res.results)

    def get_parameters(self, node_name: str, names: Iterable[str], timeout: float = 10.0):
        """Values of remote parameters (Python values) or None on timeout."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python
        names = list(names)
        req = GetParameters.Request(names=names)
        res = self.call(GetParameters, f'/{node_name.lstrip("/")}/get_parameters', req, timeout)
        if res is None:
            return None
        return {n: parameter_value_to_python(v) for n, v in zip(names, res.values)}


def float_array(values) -> Any:
    """A ``std_msgs/Float64MultiArray`` with ``values``."""
    from std_msgs.msg import Float64MultiArray
    m = Float64MultiArray()
    m.data = [float(v) for v in values]
    return m


def all_finite(msg) -> bool:
    """True if no float in ``msg`` (recursively: nested messages, arrays) is NaN or infinite."""
    import array

    def walk(x) -> bool:
        if isinstance(x, float):
            return math.isfinite(x)
        if isinstance(x, (list, tuple, array.array)):
            return all(walk(v) for v in x)
        if hasattr(x, 'get_fields_and_field_types'):
            return all(walk(getattr(x, f)) for f in x.get_fields_and_field_types())
        try:
            import numpy as np
            if isinstance(x, np.ndarray):
                return bool(np.isfinite(x).all()) if x.dtype.kind == 'f' else True
        except ImportError:  # pragma: no cover
            pass
        return True
    return walk(msg)


# ------------------------------------------------------------------------------------------
# fixtures
# ------------------------------------------------------------------------------------------

def module_domain_id(request) -> int:
    """The domain id of the requesting test module: its ``ROS_DOMAIN_ID`` attribute if it sets one,
    else :func:`domain_id_for` its name.
    """
    mod = request.module
    return int(getattr(mod, 'ROS_DOMAIN_ID', None) or domain_id_for(mod.__name__))
