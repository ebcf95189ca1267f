"""The package stays readable in pieces: the size limits of ``docs/architecture.md`` (``ast``).

No module over 500 lines, no function over 80 lines (a numba kernel, ``@njit`` / ``@jit``: 150),
and no file in ``nodes/`` of 300 lines or more (a node wires topics to a pure object and
publishes what it decides; the logic lives in the pure folders).

``KNOWN_OVER`` names what is still over a limit: it may only shrink. An entry that is no longer
over fails too, so that the list says exactly what is left (``docs/architecture.md``).
"""
import ast
import functools
from pathlib import Path

PKG = Path(__file__).resolve().parents[2] / 'origami_ros'

MODULE_LINES = 500
NODE_FILE_LINES = 300     # files in nodes/: fewer than this
FUNCTION_LINES = 80
KERNEL_LINES = 150

#: still over a limit (``path`` for a file, ``path:qualified.name`` for a function), with why
KNOWN_OVER: dict[str, str] = {}


def _is_kernel(fn: ast.FunctionDef) -> bool:
    """Decorated with numba's ``njit`` / ``jit`` (called or bare, plain or ``numba.``)."""
    for d in fn.decorator_list:
        target = d.func if isinstance(d, ast.Call) else d
        name = target.attr if isinstance(target, ast.Attribute) else getattr(target, 'id', '')
        if name in ('njit', 'jit'):
            return True
    return False


def _functions(tree: ast.AST, prefix: str = ''):
    """``(qualified name, node)`` of every function and method, nested ones included."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield prefix + node.name, node
            yield from _functions(node, f'{prefix}{node.name}.')
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, f'{prefix}{node.name}.')
        else:
            yield from _functions(node, prefix)


@functools.cache
def over_limits(root: Path = PKG) -> dict[str, str]:
    """Everything under ``root`` over a limit: key (as in ``KNOWN_OVER``) -> what is over."""
    out = {}
    for path in sorted(root.rglob('*.py')):
        rel = path.relative_to(root).as_posix()
        text = path.read_text()
        n = len(text.splitlines())
        if n > MODULE_LINES:
            out[rel] = f'{n} lines (a module: at most {MODULE_LINES})'
        elif rel.startswith('nodes/') and n >= NODE_FILE_LINES:
            out[rel] = f'{n} lines (a node file: under {NODE_FILE_LINES})'
        for name, fn in _functions(ast.parse(text, filename=str(path))):
            size = fn.end_lineno - fn.lineno + 1
            limit = KERNEL_LINES if _is_kernel(fn) else FUNCTION_LINES
            if size > limit:
                out[f'{rel}:{name}'] = f'{size} lines (at most {limit})'
    return out


def test_sizes_within_limits():
    found = dict(over_limits())
    new = {k: v for k, v in found.items() if k not in KNOWN_OVER}
    assert not new, 'over the size limits (split by concern, docs/architecture.md):\n' + \
        '\n'.join(f'  {k}: {v}' for k, v in sorted(new.items()))


def test_known_over_is_current():
    """Every entry of ``KNOWN_OVER`` is still over: the list names exactly what is left."""
    gone = sorted(k for k in KNOWN_OVER if k not in over_limits())
    assert not gone, f'no longer over a limit, remove from KNOWN_OVER: {gone}'


def test_the_check_sees_violations(tmp_path):
    """A long function, a long kernel, a long module and a long node file are all reported."""
    body = '\n'.join(f'    x{i} = {i}' for i in range(90))
    (tmp_path / 'nodes').mkdir()
    (tmp_path / 'a.py').write_text(f'def long():\n{body}\n\n\n@njit(cache=True)\ndef k():\n'
                                   f'{body}\n')
    (tmp_path / 'b.py').write_text('x = 1\n' * 501)
    (tmp_path / 'nodes' / 'n.py').write_text('x = 1\n' * 300)
    (tmp_path / 'c.py').write_text(f'class C:\n    def m(self):\n    {body}\n'.replace(
        '\n    x', '\n        x'))
    found = over_limits(tmp_path)
    assert set(found) == {'a.py:long', 'b.py', 'nodes/n.py', 'c.py:C.m'}, found
