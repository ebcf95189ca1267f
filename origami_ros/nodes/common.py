"""ROS 2 glue shared by every origami_ros node.

Nothing here knows about the manipulator; it is the thin layer the nodes share so that they all
behave the same way at the ROS boundary (``../shared/spec/ros.md``, *Conventions*):

* **Declarative parameters** (:class:`ParamSpec`, in the spirit of ``generate_parameter_library``):
  a node lists its parameters once (name, type, default, range, unit, description) and
  :func:`declare_param_table` declares each with a ``ParameterDescriptor`` carrying the static
  type, the description and a ``FloatingPointRange`` / ``IntegerRange``, so ``ros2 param describe``
  shows all of it.  Integers are accepted where a double is expected (``-p tau:=1``,
  ``ros2 param set /sim_node tau 1``): they are coerced to doubles before rclpy's static type
  check, both for command-line overrides and for later ``set_parameters`` calls (a *pre-set*
  callback).  An *on-set* callback refuses bad values (wrong type, out of range, wrong array length,
  NaN, read-only) with a message that names the parameter and the allowed range, e.g.
  ``rate_hz = -5.0 refused: must be a double in [1.0, 1000.0] Hz``.  Wrong-typed values are
  reported the same way (see :class:`OrigamiNode`), not with rclpy's nameless "Wrong parameter
  type".
* **Rate-limited warnings** keyed by *what* went wrong (:class:`ThrottledLogger`), so a flood of bad
  messages yields one warning per key and period, with a count of the suppressed repeats.
* **QoS profiles**: :data:`QOS_DEFAULT` (reliable, volatile, keep-last 10 — what
  ``ros2 topic echo`` uses by default) and :data:`QOS_LATCHED` (reliable, transient-local, depth 1,
  for state such as ``/stiffness_ready``).
* **Input validation** for ``std_msgs/Float64MultiArray`` (:func:`validate_array`): length,
  finiteness and range, returning ``(array | None, reason)``; optionally clamping.
* :func:`run_node`: the ``main()`` of every node: init, spin, clean shutdown on SIGINT / SIGTERM /
  ``KeyboardInterrupt`` without a traceback, and a clear one-line error (exit status 2) for
  configuration errors found at start-up (:class:`StartupError`, refused parameter overrides).

Usage::

    PARAMS = [
        ParamSpec('rate_hz', 'double', 50.0, 'Simulation and publishing rate.', (1.0, 1000.0),
                  unit='Hz'),
        ParamSpec('n_modules', 'int', 5, 'Number of origami modules.', (1, 20), read_only=True),
    ]

    class MyNode(OrigamiNode):
        def __init__(self, **kw):
            super().__init__('my_node', **kw)
            self.declare_param_table(PARAMS)
            rate = self.p('rate_hz')                 # always a float, even if set as an int

        def on_params_changed(self, changed):        # called after a successful runtime set
            if 'rate_hz' in changed: ...

    def main(args=None):
        return run_node(MyNode, args)
"""
from __future__ import annotations

import math
import signal
import sys
import time
from dataclasses import dataclass
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np
import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import (InvalidParameterTypeException, InvalidParameterValueException,
                              ParameterException)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)

try:  # rclpy >= Humble
    from rclpy.executors import ExternalShutdownException
except ImportError:  # pragma: no cover
    class ExternalShutdownException(Exception):  # type: ignore[no-redef]
        pass

__all__ = [
    'QOS_DEFAULT', 'QOS_LATCHED', 'ParamSpec', 'ParamError', 'StartupError', 'OrigamiNode',
    'ThrottledLogger', 'declare_param_table', 'validate_param', 'validate_array', 'run_node',
    'stamp_now',
]

# --------------------------------------------------------------------------------------------
# QoS
# --------------------------------------------------------------------------------------------

#: Default for every topic: reliable, volatile, keep last 10 (``ros2 topic echo``'s defaults).
QOS_DEFAULT = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

#: Latched state (``/stiffness_ready``): reliable, transient-local, depth 1. Subscribers must use
#: the same profile to receive the last value on connection.
QOS_LATCHED = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


# --------------------------------------------------------------------------------------------
# Parameter table
# --------------------------------------------------------------------------------------------

_TYPES = {
    'double': Parameter.Type.DOUBLE,
    'int': Parameter.Type.INTEGER,
    'bool': Parameter.Type.BOOL,
    'string': Parameter.Type.STRING,
    'double_array': Parameter.Type.DOUBLE_ARRAY,
    'int_array': Parameter.Type.INTEGER_ARRAY,
    'string_array': Parameter.Type.STRING_ARRAY,
    'bool_array': Parameter.Type.BOOL_ARRAY,
}


class ParamError(ValueError):
    """A parameter value was refused (the message names the parameter and what is allowed)."""


class StartupError(RuntimeError):
    """A configuration error found while a node starts; :func:`run_node` prints it and exits 2."""


@dataclass
class ParamSpec:
    """One row of a node's parameter table.

    :param name: parameter name.
    :param type: ``double``, ``int``, ``bool``, ``string``, ``double_array``, ``int_array``,
        ``string_array`` or ``bool_array``.
    :param default: default value (an ``int`` is fine for a ``double``).
    :param description: one line for ``ros2 param describe`` and the README.
    :param range: inclusive ``(lo, hi)`` for numbers; for arrays it bounds every element.
        ``None`` for unbounded. Use ``math.inf`` for one-sided bounds.
    :param unit: unit shown in messages and docs (``'Hz'``, ``'s'``, ``'degC'``, ...).
    :param length: required array length (``None``: any length; ``'nonempty'`` is not special).
    :param allow_empty: arrays only: whether an empty array is accepted even if ``length`` is set
        (an empty array then usually means "not given").
    :param choices: allowed values for strings/ints.
    :param read_only: refuse every change after start-up (command-line overrides still apply).
    :param check: extra validator ``check(value, node) -> str | None`` returning an error text
        (without the parameter name) or ``None``.
    """

    name: str
    type: str
    default: Any
    description: str
    range: Optional[Tuple[float, float]] = None
    unit: str = ''
    length: Optional[int] = None
    allow_empty: bool = False
    choices: Optional[Sequence[Any]] = None
    read_only: bool = False
    check: Optional[Callable[[Any, Any], Optional[str]]] = None

    def __post_init__(self):
        if self.type not in _TYPES:
            raise ValueError(f'ParamSpec {self.name}: unknown type {self.type!r}')

    @property
    def ptype(self) -> Parameter.Type:
        return _TYPES[self.type]

    def allowed(self) -> str:
        """Human-readable description of the allowed values (used in refusal messages)."""
        t = self.type.replace('_', ' ')
        unit = f' {self.unit}' if self.unit else ''
        parts = []
        if self.type.endswith('_array'):
            n = f'{self.length} ' if self.length is not None else ''
            parts.append(f'an array of {n}{self.type[:-6]}s')
            if self.allow_empty and self.length is not None:
                parts[-1] += ' (or empty)'
            if self.range is not None:
                parts.append(f'each in [{_fmt(self.range[0])}, {_fmt(self.range[1])}]{unit}')
        else:
            parts.append(f'a{"n" if t[0] in "aeiou" else ""} {t}')
            if self.range is not None:
                parts.append(f'in [{_fmt(self.range[0])}, {_fmt(self.range[1])}]{unit}')
            elif unit:
                parts.append(f'({self.unit})')
        if self.choices is not None:
            parts.append('one of ' + ', '.join(repr(c) for c in self.choices))
        return ' '.join(parts)

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor()
        d.name = self.name
        d.type = self.ptype.value
        desc = self.description
        if self.unit:
            desc += f' [{self.unit}]'
        d.description = desc
        d.read_only = self.read_only
        cons = []
        if self.range is not None:
            lo, hi = self.range
            if self.type in ('double', 'double_array') and math.isfinite(lo) and math.isfinite(hi):
                if self.type == 'double':
                    d.floating_point_range = [FloatingPointRange(
                        from_value=float(lo), to_value=float(hi), step=0.0)]
            if self.type == 'int' and abs(lo) < 2 ** 63 and abs(hi) < 2 ** 63:
                d.integer_range = [IntegerRange(from_value=int(max(lo, -2 ** 63)),
                                                to_value=int(min(hi, 2 ** 63 - 1)), step=1)]
            cons.append(f'range [{_fmt(lo)}, {_fmt(hi)}]')
        if self.length is not None:
            cons.append(f'length {self.length}' + (' or empty' if self.allow_empty else ''))
        if self.choices is not None:
            cons.append('choices: ' + ', '.join(repr(c) for c in self.choices))
        d.additional_constraints = '; '.join(cons)
        return d


def _fmt(x: float) -> str:
    if isinstance(x, float) and math.isinf(x):
        return 'inf' if x > 0 else '-inf'
    return repr(x) if isinstance(x, float) else str(x)


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_num(v) -> bool:
    return _is_int(v) or isinstance(v, (float, np.floating))


def coerce_param_value(spec: ParamSpec, value: Any) -> Any:
    """Coerce a compatible value to the spec's type (int -> double, int array -> double array,
    tuple/ndarray -> list). Returns the value unchanged when it is not compatible; validation then
    reports it."""
    if spec.type == 'double' and _is_int(value):
        return float(value)
    if spec.type == 'double_array' and isinstance(value, (list, tuple, np.ndarray)) \
            and all(_is_num(x) for x in value):
        return [float(x) for x in value]
    if spec.type.endswith('_array') and isinstance(value, (tuple, np.ndarray)):
        return list(value)
    return value


def validate_param(spec: ParamSpec, value: Any, node: Any = None) -> Optional[str]:
    """Check ``value`` against ``spec``; return ``None`` if fine, else the refusal message.

    The message always starts with the parameter name and says what is allowed, e.g.
    ``"rate_hz = -5.0 refused: must be a double in [1.0, 1000.0] Hz"``.
    """
    value = coerce_param_value(spec, value)

    def bad(why: str = '') -> str:
        shown = value if not isinstance(value, str) else repr(value)
        msg = f'{spec.name} = {shown} refused: must be {spec.allowed()}'
        return msg + (f' ({why})' if why else '')

    t = spec.type
    if t == 'double':
        if not isinstance(value, float):
            return bad(f'got {type(value).__name__}')
        if not math.isfinite(value):
            return bad('not finite')
    elif t == 'int':
        if not _is_int(value):
            return bad(f'got {type(value).__name__}')
    elif t == 'bool':
        if not isinstance(value, bool):
            return bad(f'got {type(value).__name__}')
    elif t == 'string':
        if not isinstance(value, str):
            return bad(f'got {type(value).__name__}')
    else:
        if not isinstance(value, list):
            return bad(f'got {type(value).__name__}')
        elem = {'double_array': float, 'int_array': int, 'string_array': str,
                'bool_array': bool}[t]
        for x in value:
            ok = isinstance(x, elem) and not (elem is int and isinstance(x, bool))
            if not ok:
                return bad(f'element {x!r} is {type(x).__name__}')
        if elem is float and not all(math.isfinite(x) for x in value):
            return bad('contains NaN or infinity')
        if spec.length is not None and len(value) != spec.length \
                and not (spec.allow_empty and len(value) == 0):
            return bad(f'got length {len(value)}')

    if spec.range is not None and t in ('double', 'int', 'double_array', 'int_array'):
        lo, hi = spec.range
        vals = value if isinstance(value, list) else [value]
        for x in vals:
            if not (lo <= x <= hi):
                return bad()
    if spec.choices is not None:
        vals = value if isinstance(value, list) else [value]
        for x in vals:
            if x not in spec.choices:
                return bad()
    if spec.check is not None:
        why = spec.check(value, node)
        if why:
            shown = value if not isinstance(value, str) else repr(value)
            msg = f'{spec.name} = {shown} refused: {why}'
            if spec.range is not None or spec.choices is not None or spec.length is not None:
                msg += f' (must be {spec.allowed()})'
            return msg
    return None


def declare_param_table(node: Node, specs: Iterable[ParamSpec]) -> Dict[str, ParamSpec]:
    """Declare every parameter of ``specs`` on ``node`` (typed, described, ranged).

    Command-line / launch overrides are coerced (int for double) and validated; an invalid
    override raises :class:`StartupError` naming the parameter and the allowed values. Installs,
    once per node, a pre-set callback (coercion) and an on-set callback (validation, refusal
    message). Can be called several times (e.g. a base table, then a node-specific one).
    Returns the node's whole table (name -> spec), also stored as ``node._param_specs``.
    """
    table: Dict[str, ParamSpec] = getattr(node, '_param_specs', None)
    if table is None:
        table = {}
        node._param_specs = table
        node.add_pre_set_parameters_callback(lambda params: _pre_set(node, params))
        node.add_on_set_parameters_callback(lambda params: _on_set(node, params))
    overrides = getattr(node, '_parameter_overrides', {}) or {}
    for spec in specs:
        if spec.name in table:
            raise ValueError(f'parameter {spec.name} declared twice')
        table[spec.name] = spec
        value = spec.default
        if spec.name in overrides:
            value = overrides[spec.name].value
        value = coerce_param_value(spec, value)
        why = validate_param(spec, value, node)
        if why:
            src = 'override' if spec.name in overrides else 'default'
            raise StartupError(f'parameter {why} [{src}]')
        desc = spec.descriptor()
        node._declaring = True
        try:
            if isinstance(value, list) and len(value) == 0:
                # rclpy infers BYTE_ARRAY from []; declare by type, then set the empty value.
                node.declare_parameter(spec.name, spec.ptype, desc, ignore_override=True)
                res = node._set_parameters_atomically_common(
                    [Parameter(spec.name, spec.ptype, [])], {spec.name: desc})
                if not res.successful:
                    raise StartupError(f'parameter {spec.name}: {res.reason}')
            else:
                node.declare_parameter(spec.name, value, desc, ignore_override=True)
        except (InvalidParameterValueException, InvalidParameterTypeException) as e:
            raise StartupError(f'parameter {spec.name}: {e}') from None
        finally:
            node._declaring = False
    return table


def _pre_set(node: Node, params: List[Parameter]) -> List[Parameter]:
    table = getattr(node, '_param_specs', {})
    out = []
    for p in params:
        spec = table.get(p.name)
        if spec is not None and p.type_ != Parameter.Type.NOT_SET:
            v = coerce_param_value(spec, p.value)
            if v is not p.value and validate_param(spec, v, node) is None:
                p = Parameter(p.name, spec.ptype, v)
            elif isinstance(v, list) and len(v) == 0 and p.type_ != spec.ptype:
                p = Parameter(p.name, spec.ptype, [])
        out.append(p)
    return out


def _check_params(node: Node, params: List[Parameter], declared: bool = True) -> Optional[str]:
    table = getattr(node, '_param_specs', {})
    for p in params:
        spec = table.get(p.name)
        if spec is None:
            continue
        if p.type_ == Parameter.Type.NOT_SET:
            if getattr(node, '_declaring', False):
                continue  # declared by type first, value set right after
            return f'{p.name} cannot be unset (it is {spec.allowed()})'
        if declared and spec.read_only and node.has_parameter(p.name) \
                and not getattr(node, '_declaring', False):
            return f'{p.name} is read-only (set it at start-up with -p {p.name}:=...)'
        why = validate_param(spec, p.value, node)
        if why:
            return why
    return None


def _on_set(node: Node, params: List[Parameter]) -> SetParametersResult:
    # Called during declaration too (values validated already in declare_param_table), so the
    # read-only check only applies to parameters that exist already.
    why = _check_params(node, params)
    if why:
        log = getattr(node, 'get_logger', None)
        if log is not None:
            node.get_logger().warning(f'refused parameter change: {why}')
        return SetParametersResult(successful=False, reason=why)
    return SetParametersResult(successful=True)


def _get_param(node: Node, name: str) -> Any:
    v = node.get_parameter(name).value
    spec = getattr(node, '_param_specs', {}).get(name)
    if spec is not None:
        v = coerce_param_value(spec, v)
        if spec.type.endswith('_array') and v is not None:
            v = list(v)
    return v


# --------------------------------------------------------------------------------------------
# Rate-limited warnings
# --------------------------------------------------------------------------------------------

class ThrottledLogger:
    """Warn at most once per ``period`` seconds per *key* (what went wrong), not per call site.

    ``logger.warning(..., throttle_duration_sec=...)`` throttles per call site, which would hide a
    second, different problem reported from the same line; this keys on a caller-chosen string
    (``'tendon_command/nan'``) and appends how many repeats were suppressed since the last message.
    """

    def __init__(self, logger, period: float = 2.0, clock: Callable[[], float] = time.monotonic):
        self._logger = logger
        self.period = float(period)
        self._clock = clock
        self._last: Dict[str, float] = {}
        self._suppressed: Dict[str, int] = {}

    def __call__(self, key: str, msg: str, level: str = 'warning',
                 period: Optional[float] = None) -> bool:
        """Log ``msg`` unless ``key`` was logged less than ``period`` s ago. Returns True if it
        was logged."""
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
        if level == 'warning' or level == 'warn':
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

    def info(self, key: str, msg: str, period: Optional[float] = None) -> bool:
        return self(key, msg, 'info', period)

    def error(self, key: str, msg: str, period: Optional[float] = None) -> bool:
        return self(key, msg, 'error', period)


# --------------------------------------------------------------------------------------------
# Input validation
# --------------------------------------------------------------------------------------------

def validate_array(data: Any, length: Optional[int] = None,
                   lo: Optional[float] = None, hi: Optional[float] = None,
                   *, clamp: bool = False, name: str = 'input',
                   unit: str = '') -> Tuple[Optional[np.ndarray], str]:
    """Validate the data of a ``Float64MultiArray`` (or any sequence of numbers).

    :param data: the message (its ``data`` is used) or a sequence.
    :param length: required length, or ``None``.
    :param lo, hi: allowed inclusive range of every element (either may be ``None``).
    :param clamp: when True, out-of-range (but finite) values are clamped into ``[lo, hi]`` and
        the array is returned together with a reason describing the clamping.
    :param name: what is validated, used in the reason (``'/tendon_command'``).
    :returns: ``(array, '')`` when valid; ``(array, reason)`` when accepted after clamping;
        ``(None, reason)`` when rejected (wrong length, not numbers, NaN/inf, out of range
        without ``clamp``). The array is a fresh float64 copy.
    """
    if hasattr(data, 'data') and not isinstance(data, (np.ndarray, list, tuple)):
        data = data.data
    u = f' {unit}' if unit else ''
    try:
        arr = np.array(data, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return None, f'{name}: not an array of numbers'
    if length is not None and arr.size != length:
        return None, f'{name}: expected {length} values, got {arr.size}'
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = np.flatnonzero(bad)
        kinds = sorted({'NaN' if np.isnan(arr[i]) else 'infinity' for i in idx})
        return None, (f'{name}: {" and ".join(kinds)} at index {_idx(idx)} '
                      f'(all values must be finite)')
    out_lo = arr < lo if lo is not None else np.zeros(arr.shape, bool)
    out_hi = arr > hi if hi is not None else np.zeros(arr.shape, bool)
    if out_lo.any() or out_hi.any():
        idx = np.flatnonzero(out_lo | out_hi)
        rng = f'[{_fmt(lo) if lo is not None else "-inf"}, {_fmt(hi) if hi is not None else "inf"}]'
        vals = ', '.join(f'{arr[i]:g}' for i in idx[:6])
        why = f'{name}: value(s) {vals}{u} at index {_idx(idx)} outside {rng}{u}'
        if not clamp:
            return None, why
        arr = np.clip(arr, lo if lo is not None else -np.inf, hi if hi is not None else np.inf)
        return arr, why + ', clamped'
    return arr, ''


def _idx(idx: np.ndarray) -> str:
    s = ', '.join(str(int(i)) for i in idx[:8])
    return s + (', ...' if idx.size > 8 else '')


def finite_or(arr: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """``arr`` where finite, else ``fallback`` (a last line of defence: never publish NaN)."""
    arr = np.asarray(arr, dtype=np.float64)
    ok = np.isfinite(arr)
    if ok.all():
        return arr
    return np.where(ok, arr, np.broadcast_to(fallback, arr.shape))


def stamp_now(node: Node):
    """``builtin_interfaces/Time`` for now on the node's clock."""
    return node.get_clock().now().to_msg()


# --------------------------------------------------------------------------------------------
# Base node
# --------------------------------------------------------------------------------------------

class OrigamiNode(Node):
    """``rclpy.node.Node`` with the parameter table, throttled warnings and named refusals.

    * :meth:`declare_param_table` / :meth:`p` declare and read table parameters (doubles are
      always returned as ``float``, arrays as ``list``).
    * :meth:`on_params_changed` is called with the names of parameters changed at runtime (after
      they were accepted); override it to re-create timers etc.
    * ``self.warn_throttled(key, msg)`` is a :class:`ThrottledLogger` (period from the
      ``warn_period`` constructor argument, default 2 s).
    * ``set_parameters`` / ``set_parameters_atomically`` (used by the parameter services) report
      wrong-typed values with the parameter name and allowed range, before rclpy's static type
      check would refuse them with a message that names neither.
    """

    def __init__(self, node_name: str, *, warn_period: float = 2.0, **kwargs):
        super().__init__(node_name, **kwargs)
        self.warn_throttled = ThrottledLogger(self.get_logger(), warn_period)
        self.add_post_set_parameters_callback(self._post_set)

    # parameters ------------------------------------------------------------------------------
    def declare_param_table(self, specs: Iterable[ParamSpec]) -> Dict[str, ParamSpec]:
        return declare_param_table(self, specs)

    def p(self, name: str) -> Any:
        """Value of a table parameter, coerced to its declared type."""
        return _get_param(self, name)

    def on_params_changed(self, names: List[str]) -> None:  # pragma: no cover - hook
        """Hook: parameters ``names`` were changed at runtime (already validated and stored)."""

    def _post_set(self, params: List[Parameter]) -> None:
        if not getattr(self, '_param_specs', None):
            return
        names = [p.name for p in params if p.name in self._param_specs]
        # declaration also triggers post-set callbacks; only report runtime changes
        if names and getattr(self, '_params_ready', False):
            try:
                self.on_params_changed(names)
            except Exception as e:  # never let a hook kill the parameter service
                self.get_logger().error(f'applying parameter change {names} failed: {e}')

    def params_ready(self) -> None:
        """Call at the end of ``__init__``: from now on runtime changes reach
        :meth:`on_params_changed`."""
        self._params_ready = True

    def _typed_refusal(self, params: List[Parameter]) -> Optional[SetParametersResult]:
        table = getattr(self, '_param_specs', {})
        for prm in params:
            spec = table.get(prm.name)
            if spec is None or prm.type_ == Parameter.Type.NOT_SET:
                continue
            v = coerce_param_value(spec, prm.value)
            why = validate_param(spec, v, self)
            if why is None and spec.read_only:
                why = f'{prm.name} is read-only (set it at start-up with -p {prm.name}:=...)'
            if why:
                self.get_logger().warning(f'refused parameter change: {why}')
                return SetParametersResult(successful=False, reason=why)
        return None

    def set_parameters(self, parameter_list):  # noqa: D102 - see class docstring
        results = []
        for prm in parameter_list:
            r = self._typed_refusal([prm])
            results.append(r if r is not None else super().set_parameters([prm])[0])
        return results

    def set_parameters_atomically(self, parameter_list):  # noqa: D102
        r = self._typed_refusal(list(parameter_list))
        return r if r is not None else super().set_parameters_atomically(parameter_list)


# --------------------------------------------------------------------------------------------
# main() helper
# --------------------------------------------------------------------------------------------

def run_node(node_cls: Callable[..., Node], args: Optional[List[str]] = None,
             executor=None, **node_kwargs) -> int:
    """Run one node until shutdown; the body of every node's ``main()``.

    ``rclpy.init(args)``, construct ``node_cls(**node_kwargs)``, spin, and on SIGINT / SIGTERM /
    ``KeyboardInterrupt`` / external shutdown destroy the node (so nodes can finish files in
    ``destroy_node``) and shut down without a traceback. A :class:`StartupError` or a refused
    parameter override while constructing the node is printed as one ``[ERROR]`` line and gives
    exit status 2. Returns the exit status (0 on a clean shutdown).
    """
    if args is None:
        args = sys.argv
    context_owned = not rclpy.ok()
    if context_owned:
        rclpy.init(args=args)
    node = None
    status = 0
    try:
        try:
            node = node_cls(**node_kwargs)
        except (StartupError, ParamError, ParameterException) as e:
            name = getattr(node_cls, 'NODE_NAME', getattr(node_cls, '__name__', 'node'))
            print(f'[ERROR] [{name}]: {e}', file=sys.stderr, flush=True)
            return 2
        if executor is None:
            rclpy.spin(node)
        else:
            executor.add_node(node)
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception as e:  # pragma: no cover - best effort during shutdown
                print(f'[WARN] destroy_node failed: {e}', file=sys.stderr)
        if context_owned:
            try:
                # ignore a second Ctrl-C while shutting down
                signal.signal(signal.SIGINT, signal.SIG_IGN)
            except (ValueError, OSError):  # not in the main thread
                pass
            rclpy.try_shutdown()
    return status
