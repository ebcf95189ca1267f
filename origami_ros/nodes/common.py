"""ROS 2 glue shared by every origami_ros node.

Nothing here knows about the manipulator; it is the thin layer the nodes share so that they all
behave the same way at the ROS boundary (``../shared/spec/ros.md``, *Conventions*):

* **Parameters declared once** (:class:`OrigamiNode`): each node's parameters are read from
  ``config/params/<node>.yaml`` (generate_parameter_library's schema,
  :mod:`origami_ros.param_schema`) and declared with a typed ``ParameterDescriptor`` (type,
  description, read-only, range, constraints), so ``ros2 param describe`` shows all of it. The
  node reads them from ``self.params``, a typed frozen dataclass generated from the same file
  and replaced after every accepted change. Integers are accepted where a double is declared and
  ``array.array`` (what ``ros2 param set`` delivers) where an array is. A refused value gets a
  message that names the parameter and what it allows, e.g.
  ``rate_hz = -5.0 refused: must be a double in [1.0, 1000.0]``.
* **Parameter services that cannot be killed**: rclpy's own ``set_parameters`` handler raises on
  a request with an unknown parameter type (``ValueError: 42 is not a valid Parameter.Type``),
  which ends the node's spin. :class:`OrigamiNode` replaces the callbacks of its parameter
  services (``Service.callback``, public) by handlers that validate each request against the
  schema first and answer a malformed one with a refusal; nothing a client sends raises.
* **Rate-limited warnings** keyed by *what* went wrong (:class:`ThrottledLogger`).
* **QoS profiles**: :data:`QOS_DEFAULT` (reliable, volatile, keep-last 10, ``ros2 topic echo``'s
  defaults) and :data:`QOS_LATCHED` (reliable, transient-local, depth 1, for state such as
  ``stiffness_ready``).
* **Input validation** of ``std_msgs/Float64MultiArray`` (:func:`validate_array`).
* :func:`run_node`: every node's ``main()``: clean exit 0 on SIGINT (once or several times) and
  SIGTERM, a one-line error (exit status 2) for a configuration error found at start-up.
"""
from __future__ import annotations

import math
import signal
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Mapping
from typing import Any, NamedTuple

import numpy as np
import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rcl_interfaces.srv import (
    DescribeParameters,
    GetParameters,
    GetParameterTypes,
    ListParameters,
    SetParameters,
    SetParametersAtomically,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterException,
)
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from origami_ros.param_schema import ParamDef, ParamError, ParamSchema, load_schema

__all__ = ['QOS_DEFAULT', 'QOS_LATCHED', 'StartupError', 'OrigamiNode', 'ThrottledLogger',
           'ArrayCheck', 'validate_array', 'finite_or', 'run_node', 'ShutdownFlag']

# --------------------------------------------------------------------------------------------
# QoS
# --------------------------------------------------------------------------------------------

#: Default for every topic: reliable, volatile, keep last 10 (``ros2 topic echo``'s defaults).
QOS_DEFAULT = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

#: Latched state (``stiffness_ready``, ``episode_done``): reliable, transient-local, depth 1.
#: Subscribers must use the same profile to receive the last value on connection.
QOS_LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class StartupError(RuntimeError):
    """A configuration error found while a node starts; :func:`run_node` prints it and exits 2."""


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------

_PTYPE = {
    'double': Parameter.Type.DOUBLE, 'int': Parameter.Type.INTEGER,
    'bool': Parameter.Type.BOOL, 'string': Parameter.Type.STRING,
    'double_array': Parameter.Type.DOUBLE_ARRAY, 'int_array': Parameter.Type.INTEGER_ARRAY,
    'string_array': Parameter.Type.STRING_ARRAY, 'bool_array': Parameter.Type.BOOL_ARRAY,
}
_VALID_TYPES = {t.value for t in Parameter.Type}


def descriptor(d: ParamDef) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of one schema entry (type, description, range, read-only).

    Args:
        d: the schema entry.

    Returns:
        The descriptor; ranges of finite scalar bounds become ``floating_point_range`` /
        ``integer_range``, everything else is in ``additional_constraints``.
    """
    out = ParameterDescriptor(name=d.name, type=_PTYPE[d.type].value, description=d.description,
                              read_only=d.read_only, additional_constraints=d.constraints())
    b = d.bounds()
    if b is not None and not d.is_array and all(math.isfinite(x) for x in b):
        if d.type == 'double':
            out.floating_point_range = [FloatingPointRange(from_value=float(b[0]),
                                                           to_value=float(b[1]), step=0.0)]
        elif d.type == 'int':
            out.integer_range = [IntegerRange(from_value=int(b[0]), to_value=int(b[1]), step=1)]
    return out


def _value(p: Parameter) -> Any:
    """A parameter's Python value with NOT_SET (a typed, empty array) read as ``[]``."""
    return [] if p.type_ == Parameter.Type.NOT_SET else p.value


class OrigamiNode(Node):
    """``rclpy.node.Node`` with the node's schema-declared parameters and throttled warnings.

    Subclasses set ``NODE_NAME`` (also the schema file's name), read ``self.params`` (typed),
    may override :meth:`check_params` (cross-parameter rules, e.g. ``setpoint_min <
    setpoint_max``) and :meth:`on_params_changed` (re-create timers, ...), and call
    :meth:`params_ready` at the end of ``__init__``.

    Declaration: command-line / launch overrides are read by first declaring each parameter
    dynamically typed (public API: ``declare_parameter`` then ``undeclare_parameter``), then
    coerced (int -> double), validated, and declared statically typed with
    ``ignore_override=True``; an invalid override raises :class:`StartupError` naming the
    parameter. An empty array is declared by type (``NOT_SET``, read as ``[]``), since rclpy
    infers ``BYTE_ARRAY`` from an empty list.

    Args:
        node_name: the node's name (``NODE_NAME``).
        warn_period: initial period of :attr:`warn_throttled`, s.
        **kwargs: passed to ``rclpy.node.Node``.

    Raises:
        StartupError: a parameter override is refused, or :meth:`check_params` refuses the
            start-up values.
    """

    NODE_NAME = ''

    def __init__(self, node_name: str, *, warn_period: float = 2.0, **kwargs):
        super().__init__(node_name, **kwargs)
        self.warn_throttled = ThrottledLogger(self.get_logger(), warn_period)
        try:
            self.schema: ParamSchema = load_schema(self.NODE_NAME or node_name)
        except (OSError, ParamError) as e:
            raise StartupError(f'parameter schema of {node_name}: {e}') from None
        self._declaring = True
        self._params_ready = False
        self.add_pre_set_parameters_callback(self._pre_set)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        values = {d.name: self._declare(d) for d in self.schema}
        self._declaring = False
        self.params = self.schema.typed(values)
        why = self.check_params(self.params)
        if why:
            raise StartupError(f'parameter {why}')
        self.warn_throttled.period = getattr(self.params, 'warn_period', warn_period)
        self._guard_parameter_services()

    # declaration -----------------------------------------------------------------------------
    def _declare(self, d: ParamDef) -> Any:
        probe = self.declare_parameter(d.name, None, ParameterDescriptor(dynamic_typing=True))
        given = probe.type_ != Parameter.Type.NOT_SET
        self.undeclare_parameter(d.name)
        value = d.coerce(probe.value) if given else d.default
        why = d.check(value)
        if why:
            raise StartupError(f'parameter {why} [{"override" if given else "default"}]')
        desc = descriptor(d)
        try:
            if d.is_array and len(value) == 0:
                self.declare_parameter(d.name, _PTYPE[d.type], desc, ignore_override=True)
            else:
                self.declare_parameter(d.name, value, desc, ignore_override=True)
        except (InvalidParameterValueException, InvalidParameterTypeException) as e:
            raise StartupError(f'parameter {d.name}: {e}') from None
        return value

    def check_params(self, params: Any) -> str | None:
        """Cross-parameter rules: the refusal message for ``params``, or None.

        ``params`` is the typed object a change would produce. Overridden by nodes that have
        such rules.
        """
        return None

    def on_params_changed(self, names: list[str]) -> None:
        """Hook: parameters ``names`` were changed at run time (``self.params`` is updated)."""

    def params_ready(self) -> None:
        """Call at the end of ``__init__``: from now on changes reach :meth:`on_params_changed`."""
        self._params_ready = True

    # set callbacks ---------------------------------------------------------------------------
    def _pre_set(self, params: list[Parameter]) -> list[Parameter]:
        out = []
        for p in params:
            d = self.schema.defs.get(p.name)
            if d is not None and p.type_ != Parameter.Type.NOT_SET:
                v = d.coerce(p.value)
                if d.check(v) is None:
                    p = Parameter(p.name, _PTYPE[d.type], v)
            out.append(p)
        return out

    def refusal(self, params: Iterable[Parameter]) -> str | None:
        """Why a change to ``params`` would be refused, or None if it would be accepted.

        Type, range, read-only and the node's cross-parameter rules.
        """
        values = dataclass_values(self.params)
        for p in params:
            d = self.schema.defs.get(p.name)
            if d is None:
                continue
            if p.type_ == Parameter.Type.NOT_SET:
                return f'{p.name} cannot be unset (it must be {d.allowed()})'
            why = d.check(p.value)
            if why:
                return why
            if d.read_only:
                return f'{p.name} is read-only (set it at start-up with -p {p.name}:=...)'
            values[p.name] = p.value
        return self.check_params(self.schema.typed(values))

    def _on_set(self, params: list[Parameter]) -> SetParametersResult:
        if self._declaring:         # the start-up values are checked in _declare
            return SetParametersResult(successful=True)
        why = self.refusal(params)
        if why:
            self.get_logger().warning(f'refused parameter change: {why}')
            return SetParametersResult(successful=False, reason=why)
        return SetParametersResult(successful=True)

    def _post_set(self, params: list[Parameter]) -> None:
        if self._declaring:
            return
        values = dataclass_values(self.params)
        names = [p.name for p in params if p.name in self.schema.defs]
        for p in params:
            if p.name in self.schema.defs:
                values[p.name] = _value(p)
        self.params = self.schema.typed(values)
        if 'warn_period' in names:
            self.warn_throttled.period = self.params.warn_period
        if names and self._params_ready:
            try:
                self.on_params_changed(names)
            except Exception as e:  # never let a hook kill the parameter service
                self.get_logger().error(f'applying parameter change {names} failed: {e}')

    # parameter services ----------------------------------------------------------------------
    def _guard_parameter_services(self) -> None:
        handlers = {SetParameters: self._srv_set, SetParametersAtomically: self._srv_set_atomic}
        for srv in self.services:
            if srv.srv_type in handlers:
                srv.callback = handlers[srv.srv_type]
            elif srv.srv_type in (GetParameters, GetParameterTypes, DescribeParameters,
                                  ListParameters):
                srv.callback = self._guarded(srv.callback)

    def _guarded(self, callback: Callable) -> Callable:
        def handler(request, response):
            try:
                return callback(request, response)
            except Exception as e:  # a malformed request must not end the node
                self.warn_throttled('param_service', f'malformed parameter request: {e}')
                return response
        return handler

    def _param_from_msg(self, msg) -> tuple[Parameter | None, str]:
        """``(Parameter, '')`` of a request entry, or ``(None, why)``.

        ``why`` when the entry is malformed or the schema refuses it.
        """
        if msg.value.type not in _VALID_TYPES:
            return None, (f'{msg.name}: parameter type {msg.value.type} is not a valid '
                          f'rcl_interfaces/ParameterType')
        try:
            p = Parameter.from_parameter_msg(msg)
        except (ValueError, TypeError) as e:
            return None, f'{msg.name}: malformed value: {e}'
        d = self.schema.defs.get(p.name)
        if d is not None and p.type_ != Parameter.Type.NOT_SET:
            v = d.coerce(p.value)
            if d.check(v) is None:
                p = Parameter(p.name, _PTYPE[d.type], v)
        return p, ''

    def _set_checked(self, params: list[Parameter]) -> SetParametersResult:
        why = self.refusal(params)
        if why:
            self.get_logger().warning(f'refused parameter change: {why}')
            return SetParametersResult(successful=False, reason=why)
        try:
            return self.set_parameters_atomically(params)
        except Exception as e:  # undeclared name, rclpy refusal: an answer, never a crash
            return SetParametersResult(successful=False, reason=str(e))

    def _srv_set(self, request, response):
        for msg in request.parameters:
            p, why = self._param_from_msg(msg)
            if p is None:
                self.warn_throttled('param_service', f'refused parameter change: {why}')
                response.results.append(SetParametersResult(successful=False, reason=why))
            else:
                response.results.append(self._set_checked([p]))
        return response

    def _srv_set_atomic(self, request, response):
        params = []
        for msg in request.parameters:
            p, why = self._param_from_msg(msg)
            if p is None:
                self.warn_throttled('param_service', f'refused parameter change: {why}')
                response.result = SetParametersResult(successful=False, reason=why)
                return response
            params.append(p)
        response.result = self._set_checked(params)
        return response


def dataclass_values(obj: Any) -> dict[str, Any]:
    """Field values of a (typed-parameter) dataclass instance as a dict."""
    return {k: getattr(obj, k) for k in obj.__dataclass_fields__}


# --------------------------------------------------------------------------------------------
# Rate-limited warnings
# --------------------------------------------------------------------------------------------

class ThrottledLogger:
    """Log at most once per ``period`` seconds per *key* (what went wrong), not per call site.

    ``logger.warning(..., throttle_duration_sec=...)`` throttles per call site, which would hide a
    second, different problem reported from the same line; this keys on a caller-chosen string
    (``'tendon_command/nan'``) and appends how many repeats were suppressed since the last
    message.

    Args:
        logger: an rclpy logger.
        period: shortest interval between two messages with the same key, s.
        clock: monotonic time source, s.
    """

    def __init__(self, logger, period: float = 2.0, clock: Callable[[], float] = time.monotonic):
        self._logger = logger
        self.period = float(period)
        self._clock = clock
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def __call__(self, key: str, msg: str, level: str = 'warning',
                 period: float | None = None) -> bool:
        """Log ``msg`` unless ``key`` was logged less than ``period`` s ago.

        Args:
            key: what went wrong (messages with the same key are throttled together).
            msg: the message.
            level: ``warning``, ``info``, ``error`` or ``debug``.
            period: override of the throttling period, s.

        Returns:
            Whether the message was logged.

        Raises:
            ValueError: unknown level.
        """
        now = self._clock()
        per = self.period if period is None else period
        last = self._last.get(key)
        if last is not None and now - last < per:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return False
        n = self._suppressed.pop(key, 0)
        if n:
            msg = f'{msg} ({n} similar suppressed in the last {now - last:.1f} s)'
        self._last[key] = now
        # one call site per severity: rclpy refuses a call site whose severity changes
        if level in ('warning', 'warn'):
            self._logger.warning(msg)
        elif level == 'info':
            self._logger.info(msg)
        elif level == 'error':
            self._logger.error(msg)
        elif level == 'debug':
            self._logger.debug(msg)
        else:
            raise ValueError(f'unknown log level {level!r}')
        return True

    warn = __call__

    def info(self, key: str, msg: str, period: float | None = None) -> bool:
        """:meth:`__call__` at level info."""
        return self(key, msg, 'info', period)

    def error(self, key: str, msg: str, period: float | None = None) -> bool:
        """:meth:`__call__` at level error."""
        return self(key, msg, 'error', period)


# --------------------------------------------------------------------------------------------
# Input validation
# --------------------------------------------------------------------------------------------

class ArrayCheck(NamedTuple):
    """Result of :func:`validate_array`.

    Attributes:
        array: the values as a fresh float64 array, or None when rejected.
        reason: ``''`` when valid, else what was wrong (and whether it was clamped).
        kind: ``ok``, ``type`` (not numbers), ``length``, ``nan``, ``inf`` or ``range``: a
            stable key for rate-limited warnings.
    """

    array: np.ndarray | None
    reason: str
    kind: str


def validate_array(data: Any, length: int | None = None, lo: float | None = None,
                   hi: float | None = None, *, clamp: bool = False, name: str = 'input',
                   unit: str = '') -> ArrayCheck:
    """Validate the data of a ``Float64MultiArray`` (or any sequence of numbers).

    Args:
        data: the message (its ``data`` is used) or a sequence.
        length: required length, or None.
        lo: smallest allowed value (inclusive), or None.
        hi: largest allowed value (inclusive), or None.
        clamp: out-of-range (finite) values are clamped into ``[lo, hi]`` and accepted, with a
            reason describing the clamping.
        name: what is validated, used in the reason (``'tendon_command'``).
        unit: unit shown in the reason.

    Returns:
        ``(array, '', 'ok')`` when valid; ``(array, reason, 'range')`` when accepted after
        clamping; ``(None, reason, kind)`` when rejected.
    """
    if hasattr(data, 'data') and not isinstance(data, (np.ndarray, list, tuple)):
        data = data.data
    u = f' {unit}' if unit else ''
    try:
        arr = np.array(data, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return ArrayCheck(None, f'{name}: not an array of numbers', 'type')
    if length is not None and arr.size != length:
        return ArrayCheck(None, f'{name}: expected {length} values, got {arr.size}', 'length')
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = np.flatnonzero(bad)
        kinds = sorted({'NaN' if np.isnan(arr[i]) else 'infinity' for i in idx})
        return ArrayCheck(None, f'{name}: {" and ".join(kinds)} at index {_idx(idx)} '
                                f'(all values must be finite)',
                          'nan' if 'NaN' in kinds else 'inf')
    out_lo = arr < lo if lo is not None else np.zeros(arr.shape, bool)
    out_hi = arr > hi if hi is not None else np.zeros(arr.shape, bool)
    if out_lo.any() or out_hi.any():
        idx = np.flatnonzero(out_lo | out_hi)
        lo_s = '-inf' if lo is None else repr(float(lo))
        hi_s = 'inf' if hi is None else repr(float(hi))
        rng = f'[{lo_s}, {hi_s}]'
        vals = ', '.join(f'{arr[i]:g}' for i in idx[:6])
        why = f'{name}: value(s) {vals}{u} at index {_idx(idx)} outside {rng}{u}'
        if not clamp:
            return ArrayCheck(None, why, 'range')
        arr = np.clip(arr, -np.inf if lo is None else lo, np.inf if hi is None else hi)
        return ArrayCheck(arr, why + ', clamped', 'range')
    return ArrayCheck(arr, '', 'ok')


def _idx(idx: np.ndarray) -> str:
    s = ', '.join(str(int(i)) for i in idx[:8])
    return s + (', ...' if idx.size > 8 else '')


def finite_or(arr: np.ndarray, fallback: np.ndarray | float) -> np.ndarray:
    """``arr`` where finite, else ``fallback`` (the last line of defence: never publish NaN).

    Args:
        arr: values, any shape.
        fallback: replacement values, broadcastable to ``arr``.

    Returns:
        A float64 array of ``arr``'s shape.
    """
    arr = np.asarray(arr, dtype=np.float64)
    ok = np.isfinite(arr)
    if ok.all():
        return arr
    return np.where(ok, arr, np.broadcast_to(fallback, arr.shape))


# --------------------------------------------------------------------------------------------
# main() helper
# --------------------------------------------------------------------------------------------

class ShutdownFlag:
    """SIGINT / SIGTERM handlers that only set a flag; the spin loop checks it.

    rclpy's own handler shuts the context down from inside the signal, while a timer may be
    publishing (``publisher's context is invalid``) and a second Ctrl-C (the terminal's and
    ``ros2 launch``'s) lands inside ``destroy_node``. With this flag the loop ends at its next
    wake-up, the node is destroyed while the context is still valid, and every later signal is
    ignored. Handlers can only be installed from the main thread; elsewhere this is a no-op.
    """

    def __init__(self):
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handler(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum

    def install(self) -> ShutdownFlag:
        """Install the handlers (main thread only); returns self."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handler)
            except (ValueError, OSError):  # not the main thread
                pass
        return self

    def restore(self) -> None:
        """Put the previous handlers back."""
        for sig, old in self._old.items():
            try:
                signal.signal(sig, old)
            except (ValueError, OSError):  # pragma: no cover
                pass
        self._old.clear()

    def __bool__(self) -> bool:
        return self.signum is not None


def spin_until_shutdown(node: Node, flag: ShutdownFlag, executor=None,
                        period: float = 0.1) -> None:
    """Spin ``node`` until ``flag`` is set or the context shuts down.

    An exception escaping a callback is logged (type, message and the innermost frame) and the
    node keeps running: a node never dies of what a callback met.

    Args:
        node: the node.
        flag: the shutdown flag (set by SIGINT / SIGTERM).
        executor: the executor (default: a new ``SingleThreadedExecutor``).
        period: longest wait per spin, s (the signal latency).
    """
    ex = executor or SingleThreadedExecutor(context=node.context)
    ex.add_node(node)
    log = ThrottledLogger(node.get_logger(), 2.0)
    while not flag and node.context.ok():
        try:
            ex.spin_once(timeout_sec=period)
        except (KeyboardInterrupt, ExternalShutdownException):
            break
        except Exception as e:
            where = traceback.extract_tb(e.__traceback__)[-1]
            log.error(f'callback/{type(e).__name__}',
                      f'a callback failed ({type(e).__name__}: {e}, at {where.filename}:'
                      f'{where.lineno}); the node keeps running')
    ex.remove_node(node)


def run_node(node_cls: Callable[..., Node], args: list[str] | None = None,
             **node_kwargs) -> int:
    """Run one node until SIGINT / SIGTERM; the body of every node's ``main()``.

    Signals only set a :class:`ShutdownFlag`; the node is then destroyed (nodes finish files in
    ``destroy_node``) while the context is still valid, and rclpy is shut down. Further signals
    during that are ignored. A :class:`StartupError` or refused override while constructing the
    node is printed as one ``[ERROR]`` line.

    Args:
        node_cls: the node class.
        args: command line (default ``sys.argv``).
        **node_kwargs: passed to ``node_cls``.

    Returns:
        The exit status: 0 after a clean shutdown, 2 on a start-up configuration error.
    """
    flag = ShutdownFlag().install()
    rclpy.init(args=sys.argv if args is None else args,
               signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        try:
            node = node_cls(**node_kwargs)
        except (StartupError, ParamError, ParameterException) as e:
            name = getattr(node_cls, 'NODE_NAME', getattr(node_cls, '__name__', 'node'))
            print(f'[ERROR] [{name}]: {e}', file=sys.stderr, flush=True)
            return 2
        spin_until_shutdown(node, flag)
    except KeyboardInterrupt:       # a signal before the handlers were installed
        pass
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):     # nothing interrupts the teardown
            try:
                signal.signal(sig, signal.SIG_IGN)
            except (ValueError, OSError):  # pragma: no cover - not the main thread
                pass
        if node is not None:
            try:
                node.destroy_node()
            except Exception as e:  # pragma: no cover - best effort during shutdown
                print(f'[WARN] destroy_node failed: {e}', file=sys.stderr, flush=True)
        rclpy.try_shutdown()
    return 0


def param_overrides(values: Mapping[str, Any]) -> list[Parameter]:
    """``rclpy`` parameter overrides (``Node(parameter_overrides=...)``) of a plain dict."""
    return [Parameter(k, value=v) for k, v in values.items()]
