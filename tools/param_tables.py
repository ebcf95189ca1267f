#!/usr/bin/env python3
"""Print the README's parameter tables from the nodes' declarative parameter lists.

    python tools/param_tables.py            # Markdown to stdout

The single source of truth is each node module's ``PARAMS`` (origami_ros.nodes.common.ParamSpec);
test/test_readme.py checks that the README lists every parameter.
"""
import importlib
import math

NODES = ['sim_node', 'stiffness_scheduler', 'policy_node', 'episode_recorder']


def fmt_range(p):
    if p.choices:
        return ', '.join(map(str, p.choices))
    if p.range is None:
        return ''
    lo, hi = p.range
    f = (lambda v: '∞' if v == math.inf else ('-∞' if v == -math.inf else f'{v:g}'))
    return f'[{f(lo)}, {f(hi)}]' + (f' {p.unit}' if p.unit else '')


def table(node: str) -> str:
    mod = importlib.import_module(f'origami_ros.nodes.{node}')
    rows = ['| parameter | type | default | range | description |', '|---|---|---|---|---|']
    for p in mod.PARAMS:
        d = p.default
        if isinstance(d, (list, tuple)):
            d = '[' + ', '.join(map(str, d)) + ']' if d else '[]'
        desc = p.description.replace('|', '\\|') + (' (read-only)' if p.read_only else '')
        rows.append(f'| `{p.name}` | {p.type} | `{d}` | {fmt_range(p)} | {desc} |')
    return '\n'.join(rows)


if __name__ == '__main__':
    for n in NODES:
        print(f'#### `{n}` parameters\n')
        print(table(n))
        print()
