"""Parameter services that cannot be killed (rclpy glue, mixed into ``OrigamiNode``).

rclpy's own ``set_parameters`` handler raises on a request with an unknown parameter type
(``ValueError: 42 is not a valid Parameter.Type``), which ends the node's spin.
:class:`GuardedParameterServices` replaces the callbacks of a node's parameter services
(``Service.callback``, public) by handlers that validate each request against the node's schema
first and answer a malformed one with a refusal; nothing a client sends raises.
"""
from __future__ import annotations

from collections.abc import Callable

from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import (
    DescribeParameters,
    GetParameters,
    GetParameterTypes,
    ListParameters,
    SetParameters,
    SetParametersAtomically,
)
from rclpy.parameter import Parameter

__all__ = ['GuardedParameterServices', 'PARAMETER_TYPES', 'VALID_TYPE_VALUES']

#: the schema's type names -> rclpy's parameter types
PARAMETER_TYPES = {
    'double': Parameter.Type.DOUBLE, 'int': Parameter.Type.INTEGER,
    'bool': Parameter.Type.BOOL, 'string': Parameter.Type.STRING,
    'double_array': Parameter.Type.DOUBLE_ARRAY, 'int_array': Parameter.Type.INTEGER_ARRAY,
    'string_array': Parameter.Type.STRING_ARRAY, 'bool_array': Parameter.Type.BOOL_ARRAY,
}
#: every valid ``rcl_interfaces/ParameterType`` value
VALID_TYPE_VALUES = {t.value for t in Parameter.Type}


class GuardedParameterServices:
    """The guarded parameter services (module docstring), for a node with a ``schema``.

    The node provides ``schema``, ``refusal(params)``, ``warn_throttled`` and rclpy's
    ``services``, ``set_parameters_atomically`` and ``get_logger``.
    """

    def _guard_parameter_services(self) -> None:
        handlers = {SetParameters: self._srv_set, SetParametersAtomically: self._srv_set_atomic}
        for srv in self.services:
            if srv.srv_type in handlers:
                srv.callback = handlers[srv.srv_type]
            elif srv.srv_type in (GetParameters, GetParameterTypes, DescribeParameters,
                                  ListParameters):
                srv.callback = self._guarded(srv.callback)

    def _guarded(self, callback: Callable) -> Callable:
        def handler(request: object, response: object) -> object:
            try:
                return callback(request, response)
            except Exception as e:  # a malformed request must not end the node
                self.warn_throttled('param_service', f'malformed parameter request: {e}')
                return response
        return handler

    def _param_from_msg(self, msg: object) -> tuple[Parameter | None, str]:
        """``(Parameter, '')`` of a request entry, or ``(None, why)``.

        ``why`` when the entry is malformed or the schema refuses it.
        """
        if msg.value.type not in VALID_TYPE_VALUES:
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
                p = Parameter(p.name, PARAMETER_TYPES[d.type], v)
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

    def _srv_set(self, request: object, response: object) -> object:
        for msg in request.parameters:
            p, why = self._param_from_msg(msg)
            if p is None:
                self.warn_throttled('param_service', f'refused parameter change: {why}')
                response.results.append(SetParametersResult(successful=False, reason=why))
            else:
                response.results.append(self._set_checked([p]))
        return response

    def _srv_set_atomic(self, request: object, response: object) -> object:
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
