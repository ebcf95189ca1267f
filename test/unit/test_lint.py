"""Conventions are enforced: ``ruff check`` (config in ``ruff.toml``) passes on the whole tree.

The linter is the pinned ruff of requirements.txt, run as ``python -m ruff`` from this
interpreter's environment. A second test feeds ruff a file with known violations under the same
configuration, so that a configuration that silently checks nothing cannot pass.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'ruff.toml'
# everything with Python in it that the repository ships or runs
TARGETS = ['origami_ros', 'test', 'benchmarks', 'tools', 'launch', 'setup.py']


def _ruff(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    try:
        import ruff  # noqa: F401, PLC0415 - lazy: only to give a clear message when missing
    except ImportError:
        pytest.fail('ruff is not installed in this environment: pip install -r requirements.txt')
    return subprocess.run([sys.executable, '-m', 'ruff', *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)


def test_ruff_check_passes():
    r = _ruff('check', '--config', str(CONFIG), '--no-cache', '--output-format', 'concise',
              *TARGETS)
    assert r.returncode == 0, f'ruff check found problems:\n{r.stdout}\n{r.stderr}'


BAD = '''"""A module docstring."""
from typing import Optional
import os


def f(x: Optional[int]) -> int:
    """Return x,
    spread over two summary lines."""
    return x + len(os.sep)  # LONG


def g(a):
    """Summary.

    Args:
        b: not the argument's name.
    """
    return a
'''


def test_config_catches_known_violations(tmp_path):
    """The configuration selects the rules it claims (line 99, imports, typing, Google style).

    ``g`` is public and untyped: its argument and its return are reported (ANN001, ANN201).
    """
    bad = tmp_path / 'bad.py'
    text = BAD.replace('LONG', 'x' * (100 - len(BAD.split('# LONG')[0].split('\n')[-1]) - 2))
    assert max(len(line) for line in text.splitlines()) == 100       # one over the limit
    bad.write_text(text)
    r = _ruff('check', '--config', str(CONFIG), '--no-cache', '--output-format', 'concise',
              str(bad), cwd=tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr
    for code in ('E501', 'I001', 'UP045', 'D205', 'D417', 'ANN001', 'ANN201'):
        assert f' {code} ' in r.stdout, f'{code} not reported:\n{r.stdout}'


def test_every_waiver_still_waives_something():
    """A file's waiver in ``ruff.toml`` goes once the file passes: the list only shrinks.

    Ruff does not report a per-file ignore that no longer suppresses anything (``RUF100`` covers
    ``# noqa`` only), so every rule waived for a named file is checked here against that file
    with the waivers off: a rule the file no longer breaks is a stale waiver.
    """
    ignores = tomllib.loads(CONFIG.read_text())['lint']['per-file-ignores']
    waivers = {path: codes for path, codes in ignores.items() if not set('*?[') & set(path)}
    blanket = sorted(set(ignores) - set(waivers) - {'test/**'})
    assert not blanket, f'waivers for whole folders are gone for good, not {blanket}'
    if not waivers:   # issue 22 removed the last one; a new one is checked as below
        return
    r = _ruff('check', '--config', str(CONFIG), '--config', 'lint.per-file-ignores = {}',
              '--no-cache', '--output-format', 'json', *waivers)
    assert r.returncode in (0, 1), r.stderr
    broken = {(Path(v['filename']).resolve().relative_to(ROOT).as_posix(), v['code'] or '')
              for v in json.loads(r.stdout)}
    stale = [f'{path}: {code}' for path, codes in waivers.items() for code in codes
             if not any(p == path and c.startswith(code) for p, c in broken)]
    assert not stale, ('waived in ruff.toml but no longer broken (delete the waiver):\n'
                       + '\n'.join(stale))
