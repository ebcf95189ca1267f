#!/usr/bin/env python3
"""Print the parameter tables of docs/ros.md from the nodes' parameter files.

    python tools/param_tables.py                    # Markdown to stdout
    python tools/param_tables.py --write docs/ros.md  # replace the tables of docs/ros.md in place

The single source of truth is ``config/params/<node>.yaml`` (generate_parameter_library's schema,
read by :mod:`origami_ros.node_support.parameter_schema`); test/unit/test_readme.py checks that
the tables of docs/ros.md are exactly what this prints.
"""
from __future__ import annotations

import sys
from pathlib import Path

from origami_ros.node_support.parameter_schema import ParamDef, load_schema
from origami_ros.nodes import NODES, OPTIONAL_NODES


def fmt_range(d: ParamDef) -> str:
    """The allowed-values column of one parameter (array length and bounds)."""
    size = d.validation.get('fixed_size<>') or d.validation.get('origami_ros::empty_or_fixed_size')
    parts = [f'{size[0]} values' + (' or none' if 'fixed_size<>' not in d.validation else '')]\
        if size else []
    if d.limits():
        parts.append(d.limits())
    return ', '.join(parts)


def fmt_default(d: ParamDef) -> str:
    """The default column of one parameter."""
    v = d.default
    if isinstance(v, list):
        return '[' + ', '.join(map(str, v)) + ']'
    if isinstance(v, bool):
        return str(v).lower()
    return repr(v) if isinstance(v, str) else str(v)


def table(node: str) -> str:
    """The Markdown table of ``node``'s parameters."""
    rows = ['| parameter | type | default | allowed | description |', '|---|---|---|---|---|']
    for d in load_schema(node):
        desc = d.description.replace('|', '\\|') + (' (read-only)' if d.read_only else '')
        allowed = fmt_range(d).replace('|', '\\|')
        rows.append(f'| `{d.name}` | {d.type} | `{fmt_default(d)}` | {allowed} | {desc} |')
    return '\n'.join(rows)


def tables() -> str:
    """Every node's table under a ``#### `<node>` parameters`` heading."""
    return '\n'.join(f'#### `{n}` parameters\n\n{table(n)}\n' for n in (*NODES, *OPTIONAL_NODES))


def write(path: Path) -> None:
    """Replace the tables (from the first node's heading to the end of the last table)."""
    text = path.read_text()
    start = text.index(f'#### `{NODES[0]}` parameters')
    last = text.index(f'#### `{(*NODES, *OPTIONAL_NODES)[-1]}` parameters')
    lines = text[last:].split('\n')
    i = 2
    while i < len(lines) and (lines[i].startswith('|') or not lines[i]):
        if not lines[i] and i > 3:
            break
        i += 1
    end = last + len('\n'.join(lines[:i]))
    path.write_text(text[:start] + tables().rstrip('\n') + text[end:])


if __name__ == '__main__':
    if len(sys.argv) == 3 and sys.argv[1] == '--write':
        write(Path(sys.argv[2]))
    else:
        print(tables())
