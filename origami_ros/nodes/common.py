"""ROS 2 glue shared by every origami_ros node.

Nothing here knows about the manipulator; it is the thin layer the nodes share so that they all
behave the same way at the ROS boundary (``docs/spec/ros.md``, *Conventions*):

* **Parameters declared once** (:class:`OrigamiNode`): each node's parameters are read from
  ``config/params/<node>.yaml`` (generate_parameter_library's schema,
  :mod:`origami_ros.node_support.parameter_schema`) and declared with a typed
  ``ParameterDescriptor`` (type, description, read-only, range, constraints), so ``ros2 param
  describe`` shows all of it. The node reads them from ``self.params``, a typed frozen dataclass
  generated from the same file and replaced after every accepted change. Integers are accepted
  where a double is declared and ``array.array`` (what ``ros2 param set`` delivers) where an array
  is. A refused value gets a message that names the parameter and what it allows, e.g.
  ``rate_hz = -5.0 refused: must be a double in [1.0, 1000.0]``.
* **Parameter services that cannot be killed**
  (:class:`~origami_ros.nodes.parameter_services.GuardedParameterServices`).
* **Rate-limited warnings** keyed by *what* went wrong
  (:class:`~origami_ros.node_support.throttled_log.ThrottledLogger`, ROS-free).
* **QoS profiles**: :data:`QOS_DEFAULT` (reliable, volatile, keep-last 10, ``ros2 topic echo``'s
  defaults) and :data:`QOS_LATCHED` (reliable, transient-local, depth 1, for state such as
  ``stiffness_ready``).
* **Input validation** of ``std_msgs/Float64MultiArray`` is ROS-free:
  :func:`origami_ros.node_support.validation.validate_array`.
* :func:`~origami_ros.nodes.runner.run_node`: every node's ``main()`` (re-exported here).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from origami_ros.node_support.parameter_schema import (
    ParamDef,
    ParamError,
    ParamSchema,
    dataclass_values,
    load_schema,
)
from origami_ros.node_support.process import StartupError
from origami_ros.node_support.throttled_log import ThrottledLogger
from origami_ros.nodes.parameter_services import PARAMETER_TYPES, GuardedParameterServices
from origami_ros.nodes.runner import run_node, spin_until_shutdown

__all__ = ['QOS_DEFAULT', 'QOS_LATCHED', 'OrigamiNode', 'descriptor', 'run_node',
           'spin_until_shutdown', 'param_overrides']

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



# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------

def descriptor(d: ParamDef) -> ParameterDescriptor:
    """The ``ParameterDescriptor`` of one schema entry (type, description, range, read-only).

    Args:
        d: the schema entry.

    Returns:
        The descriptor; ranges of finite scalar bounds become ``floating_point_range`` /
        ``integer_range``, everything else is in ``additional_constraints``.
    """
    out = ParameterDescriptor(name=d.name, type=PARAMETER_TYPES[d.type].value,
                              description=d.description, read_only=d.read_only,
                              additional_constraints=d.constraints())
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


class OrigamiNode(GuardedParameterServices, Node):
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

    def __init__(self, node_name: str, *, warn_period: float = 2.0, **kwargs: object):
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
                self.declare_parameter(d.name, PARAMETER_TYPES[d.type], desc, ignore_override=True)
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
                    p = Parameter(p.name, PARAMETER_TYPES[d.type], v)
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


def param_overrides(values: Mapping[str, Any]) -> list[Parameter]:
    """``rclpy`` parameter overrides (``Node(parameter_overrides=...)``) of a plain dict."""
    return [Parameter(k, value=v) for k, v in values.items()]
