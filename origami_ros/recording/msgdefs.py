"""Full ``ros2msg`` message definitions for MCAP schemas, without the ament index.

An MCAP file in the ROS 2 profile stores, per channel, a schema of encoding ``ros2msg``: the
``.msg`` text of the type followed by the text of every type it uses, each after a separator
line of 80 ``=`` and a ``MSG: pkg/Type`` line (the layout ``rosbag2`` writes and that Foxglove,
``ros2 bag`` and ``rosbags`` read).

Where the ``.msg`` files come from, in order:

1. ``<prefix>/share/<pkg>/msg/<Type>.msg`` for every prefix of ``$AMENT_PREFIX_PATH`` (a sourced
   ROS 2 install or colcon workspace);
2. the same below every directory above the message package's Python module (PyPI wheels put the
   module in ``<venv>/lib/python3.X/site-packages/<pkg>`` and the files in
   ``<venv>/share/<pkg>/msg``; a ROS install has ``/opt/ros/<distro>/lib/python3.X/site-packages``
   and ``/opt/ros/<distro>/share``), then ``sys.prefix`` / ``sys.base_prefix``;
3. if no ``.msg`` file is found, the definition is rebuilt from the generated Python class's
   rosidl introspection (``get_fields_and_field_types``): field types and names only (no comments,
   no constants, no defaults), which is all a CDR decoder needs.

:func:`message_definition` is cached per type.
"""
from __future__ import annotations

import functools
import importlib
import importlib.util
import os
import re
import sys
from pathlib import Path
from typing import Dict, List, Optional, Tuple

__all__ = ['normalize_type', 'message_definition', 'find_msg_file', 'import_message',
           'SEPARATOR', 'PRIMITIVES']

SEPARATOR = '=' * 80

PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
              'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'}

# rosidl (IDL) names -> .msg names, for the introspection fallback
_IDL_TO_MSG = {'boolean': 'bool', 'octet': 'byte', 'char': 'char', 'float': 'float32',
               'double': 'float64', 'long double': 'float64', 'int8': 'int8', 'uint8': 'uint8',
               'int16': 'int16', 'uint16': 'uint16', 'int32': 'int32', 'uint32': 'uint32',
               'int64': 'int64', 'uint64': 'uint64', 'string': 'string', 'wstring': 'wstring'}


def normalize_type(name: str) -> str:
    """``pkg/msg/Type`` for ``pkg/msg/Type`` or ``pkg/Type``; ValueError otherwise."""
    parts = [p for p in str(name).strip().strip('/').split('/') if p]
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] != 'msg' or not all(re.match(r'^[A-Za-z_]\w*$', p)
                                                       for p in parts):
        raise ValueError(f'bad message type {name!r}: expected pkg/msg/Type')
    return '/'.join(parts)


def _short(full: str) -> str:
    pkg, _, typ = full.split('/')
    return f'{pkg}/{typ}'


def import_message(name: str):
    """The generated Python class of message type ``name`` (ValueError if not installed)."""
    pkg, sub, typ = normalize_type(name).split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.{sub}'), typ)
    except (ImportError, AttributeError):
        raise ValueError(f'message type {name!r} not found (is the {pkg} message package '
                         f'installed?)') from None


def _share_dirs(pkg: str) -> List[Path]:
    dirs: List[Path] = []
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        if prefix:
            dirs.append(Path(prefix) / 'share')
    try:
        spec = importlib.util.find_spec(pkg)
    except (ImportError, ValueError):
        spec = None
    if spec is not None:
        locs = list(spec.submodule_search_locations or [])
        if not locs and spec.origin:
            locs = [str(Path(spec.origin).parent)]
        for loc in locs:
            for parent in Path(loc).resolve().parents:
                dirs.append(parent / 'share')
    dirs += [Path(sys.prefix) / 'share', Path(sys.base_prefix) / 'share']
    seen, out = set(), []
    for d in dirs:
        if d not in seen:
            seen.add(d)
            out.append(d)
    return out


def find_msg_file(name: str) -> Optional[Path]:
    """Path of the ``.msg`` file of type ``name``, or None."""
    pkg, _, typ = normalize_type(name).split('/')
    for share in _share_dirs(pkg):
        p = share / pkg / 'msg' / f'{typ}.msg'
        if p.is_file():
            return p
    return None


def _strip_comment(line: str) -> str:
    # '#' starts a comment except inside a quoted string default/constant value; the type token
    # (all we parse) never contains one, so a plain split is enough for dependency extraction.
    return line.split('#', 1)[0].strip()


def _base_type(token: str) -> str:
    t = token.split('[', 1)[0]            # arrays: T[], T[3], T[<=3]
    t = t.split('<=', 1)[0]               # bounded strings: string<=10
    return t


def _dependencies(text: str, pkg: str) -> List[str]:
    deps = []
    for raw in text.splitlines():
        line = _strip_comment(raw)
        if not line:
            continue
        tok = line.split()[0]
        if '=' in tok:                     # 'int32 X=1' split oddly; constant of primitive type
            continue
        base = _base_type(tok)
        if base in PRIMITIVES or base in ('time', 'duration'):
            continue
        if base == 'Header':               # ROS 1 legacy spelling
            dep = 'std_msgs/msg/Header'
        elif '/' in base:
            dep = normalize_type(base)
        else:
            dep = f'{pkg}/msg/{base}'
        if dep not in deps:
            deps.append(dep)
    return deps


def _idl_field_type(t: str) -> Tuple[str, str]:
    """(base .msg type, array suffix) of a ``get_fields_and_field_types`` type string."""
    suffix = ''
    m = re.match(r'^sequence<(.+?)(?:,\s*(\d+))?>$', t)
    if m:
        t, bound = m.group(1), m.group(2)
        suffix = f'[<={bound}]' if bound else '[]'
    else:
        m = re.match(r'^(.+)\[(\d+)\]$', t)
        if m:
            t, suffix = m.group(1), f'[{m.group(2)}]'
    bound = ''
    m = re.match(r'^(w?string)<(\d+)>$', t)
    if m:
        t, bound = m.group(1), f'<={m.group(2)}'
    if t in _IDL_TO_MSG:
        return _IDL_TO_MSG[t] + bound, suffix
    return t, suffix                      # 'pkg/Type'


def _introspected_text(name: str) -> str:
    cls = import_message(name)
    lines = []
    for field, t in cls.get_fields_and_field_types().items():
        base, suffix = _idl_field_type(t)
        lines.append(f'{base}{suffix} {field}')
    return '\n'.join(lines) + '\n'


@functools.lru_cache(maxsize=None)
def _own_text(name: str) -> Tuple[str, str]:
    """(text of the type's own definition, source description)."""
    p = find_msg_file(name)
    if p is not None:
        return p.read_text(), str(p)
    return _introspected_text(name), 'introspection'


@functools.lru_cache(maxsize=None)
def message_definition(name: str) -> str:
    """The full ``ros2msg`` definition of ``name`` (its text, then every dependency, depth first,
    each once)."""
    full = normalize_type(name)
    text, _ = _own_text(full)
    order: List[str] = []
    texts: Dict[str, str] = {}

    def visit(t: str, txt: str):
        pkg = t.split('/')[0]
        for dep in _dependencies(txt, pkg):
            if dep == full or dep in texts:
                continue
            dtxt, _ = _own_text(dep)
            texts[dep] = dtxt
            order.append(dep)
            visit(dep, dtxt)
    visit(full, text)
    parts = [text.rstrip('\n')]
    for dep in order:
        parts.append(f'{SEPARATOR}\nMSG: {_short(dep)}\n{texts[dep].rstrip(chr(10))}')
    return '\n'.join(parts) + '\n'
