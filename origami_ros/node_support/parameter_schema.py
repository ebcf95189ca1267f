"""Node parameters declared once, in YAML files in ``generate_parameter_library``'s schema.

Each node's parameters live in ``config/params/<node>.yaml``::

    sim_node:                      # the node name (one top-level key)
      rate_hz:
        type: double               # bool, int, double, string, bool_array, int_array,
                                   # double_array, string_array
        default_value: 50.0
        description: "Simulation and publishing rate (Hz)."
        read_only: false           # optional, default false
        validation:                # optional, validators by name with their arguments
          bounds<>: [1.0, 1000.0]

``generate_parameter_library`` (gpl) generates C++/Python from such a file at build time; it is
not on PyPI, so this module is the small reader for the part of its schema the nodes use:
``type``, ``default_value``, ``description``, ``read_only``, ``additional_constraints`` and these
gpl validators (same names, same arguments):

=========================  ==================================================================
``bounds<>: [lo, hi]``     scalar in ``[lo, hi]``
``lt<>`` ``gt<>``          scalar ``<`` / ``>`` the argument; ``lt_eq<>`` ``gt_eq<>`` inclusive
``one_of<>: [[a, b]]``     scalar is one of the listed values
``fixed_size<>: [n]``      array (or string) of exactly ``n`` elements
``size_lt<>`` ``size_gt<>``  array length below / above the argument
``not_empty<>: []``        array or string not empty
``unique<>: []``           array without duplicates
``element_bounds<>``       every array element in ``[lo, hi]``
=========================  ==================================================================

Two extensions, both optional: custom validators named ``origami_ros::<name>`` (gpl's custom
validator convention, a function registered in :data:`CUSTOM_VALIDATORS`; arguments as for
built-in ones) and ``default_from: <config>.<key>`` (the default is read from
``config/<config>.yaml``, so a fact such as the heater time constant lives in one file).

Values are checked the way ``ros2 param set`` delivers them: an ``int`` is accepted where a
``double`` is declared, ``array.array`` / tuples / numpy arrays where an array is declared, and
doubles must be finite. :meth:`ParamSchema.typed` builds the node's typed parameter object (a
frozen dataclass generated from the schema, e.g. ``params.rate_hz`` is a ``float``).

Pure Python (no rclpy): the parameter tables of docs/ros.md (``tools/param_tables.py``) and the
tests read the same files.
"""
from __future__ import annotations

import array
import dataclasses
import math
import os
import re
import tempfile
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from origami_ros.locate import config_dir, load_config

__all__ = ['ParamDef', 'ParamSchema', 'ParamError', 'CUSTOM_VALIDATORS', 'load_schema',
           'schema_path', 'is_valid_ros_name', 'dataclass_values']

#: Python type of each schema type (the typed object's field types).
PY_TYPES: dict[str, Any] = {
    'bool': bool, 'int': int, 'double': float, 'string': str,
    'bool_array': list[bool], 'int_array': list[int], 'double_array': list[float],
    'string_array': list[str],
}
_ELEM: dict[str, type] = {'bool_array': bool, 'int_array': int, 'double_array': float,
                          'string_array': str}
_COMPARE: dict[str, Callable[[Any, Any], bool]] = {
    'lt<>': lambda x, v: x < v, 'gt<>': lambda x, v: x > v,
    'lt_eq<>': lambda x, v: x <= v, 'gt_eq<>': lambda x, v: x >= v,
}
_KNOWN_KEYS = {'type', 'default_value', 'description', 'read_only', 'validation',
               'additional_constraints', 'default_from'}


class ParamError(ValueError):
    """A parameter file or value is malformed (the message names the parameter)."""


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _is_num(v: Any) -> bool:
    return _is_int(v) or isinstance(v, (float, np.floating))


def _fmt(x: Any) -> str:
    if isinstance(x, float):
        return ('inf' if x > 0 else '-inf') if math.isinf(x) else repr(x)
    return repr(x) if isinstance(x, str) else str(x)


def is_valid_ros_name(name: str) -> bool:
    """Whether ``name`` is a valid ROS 2 topic name.

    Absolute ``/a/b``, relative ``a/b`` or private ``~/a``, by the rules of
    ``rcl_validate_topic_name`` (no substitutions).
    """
    return bool(re.fullmatch(r'(~/|/)?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*', name)) \
        and '__' not in name


# ------------------------------------------------------------------------------------------
# custom validators (gpl's "custom validator" hook): fn(value, *args) -> error text or None
# ------------------------------------------------------------------------------------------

def _known_task(value: str) -> str | None:
    if not value:
        return None
    from origami_ros.envs.tasks import task_names  # noqa: PLC0415 - lazy: envs loads the model
    names = task_names()
    if value not in names:
        return f'unknown task (available: {", ".join(sorted(names)) or "none"})'
    return None


def _design_file(value: str) -> str | None:
    if not value:
        return None
    from origami_ros.control.design_file import load_design_stiffness  # noqa: PLC0415 - lazy: numpy only
    try:
        load_design_stiffness(value)
    except (OSError, ValueError, KeyError) as e:
        return str(e)
    return None


def _topic_names(value: list[str]) -> str | None:
    for t in value:
        if not is_valid_ros_name(t):
            return f'{t!r} is not a valid topic name'
    return None


def _topic_types(value: list[str]) -> str | None:
    from origami_ros.recording import import_message, normalize_type  # noqa: PLC0415 - lazy
    for item in value:
        topic, sep, typ = item.partition('=')
        if not sep:
            return f'{item!r}: expected "topic=pkg/msg/Type"'
        if not is_valid_ros_name(topic):
            return f'{item!r}: {topic!r} is not a valid topic name'
        try:
            import_message(normalize_type(typ))    # a type that exists, not only its syntax
        except ValueError as e:
            return f'{item!r}: {e}'
    return None


def _empty_or_fixed_size(value: list, n: int) -> str | None:
    return None if len(value) in (0, n) else f'need {n} values or none, got {len(value)}'


def _not_blank(value: str) -> str | None:
    return None if value.strip() else 'must not be empty'


def _creatable_dir(value: str) -> str | None:
    # The directory exists and is writable, or its nearest existing ancestor is a directory in
    # which a directory can be made (so mkdir -p will succeed). Permissions alone do not tell
    # (root passes os.access everywhere, /proc and read-only mounts refuse all the same), so a
    # temporary directory is made there and removed again: nothing is left behind.
    if not value.strip():
        return 'must not be empty'
    p = Path(value).expanduser().absolute()
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                return f'cannot be created: {q} is not a directory'
            what = 'the directory' if q == p else f'its parent {q}'
            if not os.access(q, os.W_OK | os.X_OK):
                return f'cannot be written: {what} is not writable'
            try:
                os.rmdir(tempfile.mkdtemp(prefix='.origami-check-', dir=q))
            except OSError as e:
                return f'cannot be written: {what} refuses a new directory ({e.strerror})'
            return None
    return 'cannot be created: no existing parent directory'  # pragma: no cover - / exists


CUSTOM_VALIDATORS: dict[str, Callable[..., str | None]] = {
    'origami_ros::known_task': _known_task,
    'origami_ros::design_file': _design_file,
    'origami_ros::topic_names': _topic_names,
    'origami_ros::topic_types': _topic_types,
    'origami_ros::empty_or_fixed_size': _empty_or_fixed_size,
    'origami_ros::not_blank': _not_blank,
    'origami_ros::creatable_dir': _creatable_dir,
}


# ------------------------------------------------------------------------------------------
# one parameter
# ------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ParamDef:
    """One parameter of a node's schema.

    Attributes:
        name: parameter name.
        type: schema type (``double``, ``int``, ``bool``, ``string``, ``*_array``).
        default: default value, already coerced to ``type``.
        description: one line for ``ros2 param describe`` and docs/ros.md (units in it).
        read_only: refuse every change after start-up (start-up overrides still apply).
        validation: validator name -> list of arguments, in file order.
        additional_constraints: free text shown by ``ros2 param describe``.
    """

    name: str
    type: str
    default: Any
    description: str
    read_only: bool = False
    validation: dict[str, list] = field(default_factory=dict)
    additional_constraints: str = ''

    @property
    def is_array(self) -> bool:
        """Whether the type is one of the ``*_array`` types."""
        return self.type.endswith('_array')

    def bounds(self) -> tuple[float, float] | None:
        """``(lo, hi)`` of ``bounds<>`` (scalars) or ``element_bounds<>`` (arrays), or None."""
        b = self.validation.get('element_bounds<>' if self.is_array else 'bounds<>')
        return None if b is None else (b[0], b[1])

    def coerce(self, value: Any) -> Any:
        """``value`` converted to this type where that loses nothing.

        int -> double, any sequence (``array.array``, tuple, ndarray) -> list, int elements ->
        double elements; anything else is returned unchanged so that :meth:`check` reports it.
        """
        if self.type == 'double' and _is_int(value):
            return float(value)
        if self.type == 'int' and isinstance(value, np.integer):
            return int(value)
        if self.is_array and isinstance(value, (list, tuple, array.array, np.ndarray)):
            seq = list(value)
            if self.type == 'double_array' and all(_is_num(x) for x in seq):
                return [float(x) for x in seq]
            if self.type == 'int_array' and all(_is_int(x) for x in seq):
                return [int(x) for x in seq]
            return seq
        return value

    def limits(self) -> str:
        """The value constraints in words (bounds, choices), without the type; may be empty."""
        parts = []
        b = self.bounds()
        if b is not None:
            parts.append(('each ' if self.is_array else '') + f'in [{_fmt(b[0])}, {_fmt(b[1])}]')
        for key, word in (('gt<>', '>'), ('gt_eq<>', '>='), ('lt<>', '<'), ('lt_eq<>', '<=')):
            if key in self.validation:
                parts.append(f'{word} {_fmt(self.validation[key][0])}')
        if 'one_of<>' in self.validation:
            parts.append('one of ' + ', '.join(_fmt(c) for c in self.validation['one_of<>'][0]))
        return ' '.join(parts)

    def allowed(self) -> str:
        """What the parameter accepts, in words (used in refusal messages)."""
        if self.is_array:
            n = self.validation.get('fixed_size<>')
            n = n or self.validation.get('origami_ros::empty_or_fixed_size')
            what = f'an array of {f"{n[0]} " if n else ""}{self.type[:-6]}s'
            if 'origami_ros::empty_or_fixed_size' in self.validation:
                what += ' (or empty)'
        else:
            what = f'a{"n" if self.type[0] in "aeiou" else ""} {self.type}'
        lim = self.limits()
        return f'{what} {lim}' if lim else what

    def constraints(self) -> str:
        """Constraint text for ``ParameterDescriptor.additional_constraints``."""
        text = 'must be ' + self.allowed()
        return f'{text}; {self.additional_constraints}' if self.additional_constraints else text

    def _type_error(self, value: Any) -> str | None:
        t = self.type
        if t == 'double':
            if not isinstance(value, float):
                return f'got {type(value).__name__}'
            if not math.isfinite(value):
                return 'not finite'
        elif t == 'int' and not _is_int(value):
            return f'got {type(value).__name__}'
        elif t == 'bool' and not isinstance(value, bool):
            return f'got {type(value).__name__}'
        elif t == 'string' and not isinstance(value, str):
            return f'got {type(value).__name__}'
        elif self.is_array:
            if not isinstance(value, list):
                return f'got {type(value).__name__}'
            elem = _ELEM[t]
            for x in value:
                if not isinstance(x, elem) or (elem is int and isinstance(x, bool)):
                    return f'element {x!r} is {type(x).__name__}'
            if elem is float and not all(math.isfinite(x) for x in value):
                return 'contains NaN or infinity'
        return None

    def check(self, value: Any) -> str | None:
        """``None`` if ``value`` (coerced first) is acceptable, else the refusal message.

        The message starts with the parameter name and says what is allowed, e.g.
        ``rate_hz = -5.0 refused: must be a double in [1.0, 1000.0]``.
        """
        value = self.coerce(value)
        shown = repr(value) if isinstance(value, str) else value

        def bad(why: str = '') -> str:
            return (f'{self.name} = {shown} refused: must be {self.allowed()}'
                    + (f' ({why})' if why else ''))

        why = self._type_error(value)
        if why:
            return bad(why)
        vals = value if self.is_array else [value]
        for key, args in self.validation.items():
            if key in ('bounds<>', 'element_bounds<>'):
                if any(not (args[0] <= x <= args[1]) for x in vals):
                    return bad()
            elif key in _COMPARE:
                if not all(_COMPARE[key](x, args[0]) for x in vals):
                    return bad()
            elif key == 'one_of<>':
                if any(x not in args[0] for x in vals):
                    return bad()
            elif key == 'fixed_size<>':
                if len(value) != args[0]:
                    return bad(f'got length {len(value)}')
            elif key == 'size_lt<>':
                if not len(value) < args[0]:
                    return bad(f'got length {len(value)}')
            elif key == 'size_gt<>':
                if not len(value) > args[0]:
                    return bad(f'got length {len(value)}')
            elif key == 'not_empty<>':
                if len(value) == 0:
                    return bad('empty')
            elif key == 'unique<>':
                if len(set(value)) != len(value):
                    return bad('contains duplicates')
            else:
                why = CUSTOM_VALIDATORS[key](value, *args)
                if why:
                    return f'{self.name} = {shown} refused: {why}'
        return None


# ------------------------------------------------------------------------------------------
# a node's schema
# ------------------------------------------------------------------------------------------

def schema_path(node: str) -> Path:
    """``config/params/<node>.yaml`` of the package's configuration directory."""
    return config_dir() / 'params' / f'{node}.yaml'


def _default_from(ref: str, where: str) -> Any:
    cfg_name, _, key = ref.partition('.')
    if not key:
        raise ParamError(f'{where}: default_from must be "<config>.<key>", got {ref!r}')
    cfg = load_config(cfg_name)
    section = cfg.get(cfg_name, cfg) if isinstance(cfg, dict) else {}
    if key not in section:
        raise ParamError(f'{where}: config/{cfg_name}.yaml has no {key!r}')
    return section[key]


class ParamSchema:
    """The parameters of one node, in file order (see the module docstring).

    Args:
        node: node name (the file's top-level key).
        defs: the parameters.
    """

    def __init__(self, node: str, defs: list[ParamDef]):
        self.node = node
        self.defs: dict[str, ParamDef] = {d.name: d for d in defs}
        fields_ = [(d.name, PY_TYPES[d.type]) for d in defs]
        cls_name = ''.join(w.capitalize() for w in node.split('_')) + 'Params'
        self.cls = dataclasses.make_dataclass(cls_name, fields_, frozen=True)
        self.cls.__doc__ = f'Typed parameters of {node} (generated from {node}.yaml).'

    @classmethod
    def from_mapping(cls, data: Mapping, where: str = '<schema>') -> ParamSchema:
        """Parse a schema mapping ``{node: {param: {type, default_value, ...}}}``.

        Raises:
            ParamError: malformed schema (unknown type or validator, bad default), naming the
                parameter.
        """
        if not isinstance(data, Mapping) or len(data) != 1:
            raise ParamError(f'{where}: expected one top-level key (the node name)')
        (node, params), = data.items()
        if not isinstance(params, Mapping):
            raise ParamError(f'{where}: {node}: expected a mapping of parameters')
        defs = []
        for name, spec in params.items():
            loc = f'{where}: {node}.{name}'
            if not isinstance(spec, Mapping):
                raise ParamError(f'{loc}: expected a mapping')
            unknown = set(spec) - _KNOWN_KEYS
            if unknown:
                raise ParamError(f'{loc}: unknown key(s) {sorted(unknown)}')
            typ = spec.get('type')
            if typ not in PY_TYPES:
                raise ParamError(f'{loc}: unknown type {typ!r} (one of {sorted(PY_TYPES)})')
            if 'default_from' in spec:
                default = _default_from(spec['default_from'], loc)
            elif 'default_value' in spec:
                default = spec['default_value']
            else:
                raise ParamError(f'{loc}: no default_value')
            validation = dict(spec.get('validation') or {})
            for key, args in validation.items():
                if not (key.endswith('<>') or key in CUSTOM_VALIDATORS):
                    raise ParamError(f'{loc}: unknown validator {key!r}')
                if key.endswith('<>') and key not in _BUILTIN:
                    raise ParamError(f'{loc}: validator {key!r} is not supported here')
                validation[key] = list(args or [])
            d = ParamDef(name=str(name), type=typ, default=None,
                         description=str(spec.get('description', '')).strip(),
                         read_only=bool(spec.get('read_only', False)), validation=validation,
                         additional_constraints=str(spec.get('additional_constraints', '')))
            d = dataclasses.replace(d, default=d.coerce(default))
            why = d.check(d.default)
            if why:
                raise ParamError(f'{loc}: default {why}')
            defs.append(d)
        return cls(str(node), defs)

    def typed(self, values: Mapping[str, Any]) -> Any:
        """The typed parameter object (frozen dataclass) of ``values``.

        Values are coerced; missing names take their defaults.
        """
        return self.cls(**{n: d.coerce(values.get(n, d.default)) for n, d in self.defs.items()})

    def defaults(self) -> Any:
        """The typed parameter object of the defaults."""
        return self.typed({})

    def check(self, values: Mapping[str, Any]) -> str | None:
        """The first refusal message of ``values`` (unknown names ignored), or None."""
        for n, v in values.items():
            d = self.defs.get(n)
            if d is not None:
                why = d.check(v)
                if why:
                    return why
        return None

    def __iter__(self) -> Iterator[ParamDef]:
        return iter(self.defs.values())


_BUILTIN = {'bounds<>', 'element_bounds<>', 'lt<>', 'gt<>', 'lt_eq<>', 'gt_eq<>', 'one_of<>',
            'fixed_size<>', 'size_lt<>', 'size_gt<>', 'not_empty<>', 'unique<>'}

_CACHE: dict[str, ParamSchema] = {}


def load_schema(node: str, path: str | Path | None = None) -> ParamSchema:
    """The schema of ``node`` from ``config/params/<node>.yaml`` (or ``path``), cached."""
    key = str(path) if path is not None else node
    if key not in _CACHE:
        p = Path(path) if path is not None else schema_path(node)
        with open(p) as f:
            data = yaml.safe_load(f)
        _CACHE[key] = ParamSchema.from_mapping(data, where=p.name)
    return _CACHE[key]


def dataclass_values(obj: Any) -> dict[str, Any]:
    """Field values of a (typed-parameter) dataclass instance as a dict."""
    return {k: getattr(obj, k) for k in obj.__dataclass_fields__}
