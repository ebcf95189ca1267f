"""The package's import graph stays a layering (read from the source with ``ast``).

No import cycle, no private name imported across modules, and the pure logic imports no rclpy.
"""
import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[2] / 'origami_ros'

#: Folders (and root modules) whose code is ROS-free: the nodes (and the CLI that launches them)
#: are the only rclpy users.
ROS_FREE = ('model', 'envs', 'coopt', 'design', 'control', 'guard', 'sim', 'evaluation',
            'calibration', 'node_support', 'recording', 'viz', 'locate')


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PKG.rglob('*.py')):
        parts = p.relative_to(PKG.parent).with_suffix('').parts
        if parts[-1] == '__init__':
            parts = parts[:-1]
        out['.'.join(parts)] = p
    return out


MODULES = _modules()


def _imports(name: str, path: Path):
    """``(target module, imported names, line)`` of every import in a module, lazy ones too."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = name if path.name == '__init__.py' else name.rpartition('.')[0]
    # `if TYPE_CHECKING:` imports are for annotations only: they never run
    typing_only = {id(n) for block in ast.walk(tree) if isinstance(block, ast.If)
                   and ast.unparse(block.test) in ('TYPE_CHECKING', 'typing.TYPE_CHECKING')
                   for stmt in block.body for n in ast.walk(stmt)}
    for node in ast.walk(tree):
        if id(node) in typing_only:
            continue
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, (), node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split('.')[:len(package.split('.')) - (node.level - 1)]
                target = '.'.join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ''
            yield target, tuple(a.name for a in node.names), node.lineno


def _graph() -> dict[str, set[str]]:
    """Module -> the package modules its imports execute (a package's ``__init__`` included)."""
    graph = {}
    for name, path in MODULES.items():
        own = {'.'.join(name.split('.')[:i]) for i in range(1, name.count('.') + 2)}
        deps = set()
        for target, names, _ in _imports(name, path):
            if not target.startswith('origami_ros'):
                continue
            hit = [f'{target}.{n}' for n in names if f'{target}.{n}' in MODULES]
            for t in [target, *hit]:
                parts = t.split('.')
                # importing a.b.c runs a/__init__, a/b/__init__ and a/b/c; those of the
                # importing module's own packages are already running
                deps |= {m for m in ('.'.join(parts[:i]) for i in range(1, len(parts) + 1))
                         if m in MODULES and m not in own}
        graph[name] = deps - {name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_walk_sees_the_package():
    """The graph covers the package's folders, and a known import edge is in it."""
    assert {'origami_ros.model.forward', 'origami_ros.control.policy_controller',
            'origami_ros.guard.command_guard', 'origami_ros.nodes.policy_node'} <= set(MODULES)
    graph = _graph()
    assert 'origami_ros.control.resync' in graph['origami_ros.control.policy_controller']
    # a package's __init__ counts as executed by an import from the package
    assert 'origami_ros.model' in graph['origami_ros.guard.command_guard']


def test_cycle_detection_finds_a_cycle():
    """The detector itself: a three-module ring and a self-contained pair are found."""
    ring = {'a': {'b'}, 'b': {'c'}, 'c': {'a'}, 'd': {'a'}, 'e': {'f'}, 'f': {'e'}}
    assert sorted(_cycles(ring)) == [['a', 'b', 'c'], ['e', 'f']]
    assert _cycles({'a': {'b'}, 'b': set()}) == []


def test_no_import_cycle():
    """No two modules of the package import each other, directly or through others."""
    cycles = _cycles(_graph())
    assert not cycles, f'import cycles: {cycles}'


def test_no_private_name_imported_across_modules():
    """``from origami_ros.x import _name`` only inside ``origami_ros.x`` itself."""
    bad = []
    for name, path in MODULES.items():
        for target, names, line in _imports(name, path):
            if not target.startswith('origami_ros') or target == name:
                continue
            for n in names:
                if n.startswith('_') and not n.startswith('__'):
                    bad.append(f'{path.relative_to(PKG.parent)}:{line}: {n} from {target}')
    assert not bad, 'private names imported across modules:\n' + '\n'.join(bad)


@pytest.mark.parametrize('part', ROS_FREE)
def test_pure_logic_imports_no_rclpy(part):
    """Pure logic imports no rclpy or ROS message packages; only ``nodes`` and ``cli`` do."""
    ros = ('rclpy', 'rcl_interfaces', 'std_msgs', 'sensor_msgs', 'geometry_msgs', 'std_srvs')
    files = {n: p for n, p in MODULES.items()
             if n == f'origami_ros.{part}' or n.startswith(f'origami_ros.{part}.')}
    assert files, part
    bad = [f'{p.relative_to(PKG.parent)}:{line}: {t}' for n, p in files.items()
           for t, _, line in _imports(n, p) if t.split('.')[0] in ros]
    assert not bad, '\n'.join(bad)


def test_every_folder_is_a_package():
    """Every folder of Python modules has an ``__init__.py`` (``find_packages`` installs it)."""
    missing = sorted(str(d.relative_to(PKG.parent)) for d in {p.parent for p in PKG.rglob('*.py')}
                     if not (d / '__init__.py').is_file())
    assert not missing, f'folders without __init__.py (not installed): {missing}'
