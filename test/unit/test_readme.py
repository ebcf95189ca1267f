"""The README and docs/ stay true: commands parse, files and links exist, tables are generated.

* Every shell command in a fenced ``bash`` block of the README and of the pages of ``docs/`` is
  checked by the program it names: a console script or a ``python`` script is parsed by its own
  argument parser (``main(argv)`` stops right after ``parse_args``), so a renamed or removed
  flag fails; a node's ``--ros-args -p name:=value`` is checked against the node's parameter
  schema; ``make X`` must be a target (``make -n``); a ``ros2 launch`` file must exist.
* Every repository path in backticks and every relative link resolves.
* The parameter tables of ``docs/ros.md`` are what ``tools/param_tables.py`` prints.

The README's console scripts are started, and its quick-start that drives the arm is run as
written, in ``test/science/test_readme_quickstart.py``.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import importlib.util
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from doc_helpers import shell_commands

from origami_ros.node_support.parameter_schema import load_schema
from origami_ros.nodes import NODES, OPTIONAL_NODES

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / 'docs'
README = ROOT / 'README.md'
PAGES = [README, *sorted(DOCS.glob('*.md'))]          # docs/spec/ is copied, not ours
sys.path.insert(0, str(ROOT / 'tools'))
import param_tables  # noqa: E402

ALL_NODES = (*NODES, *OPTIONAL_NODES)
NOT_HERE = {'ros2', 'colcon'}     # full ROS 2 installs only: checked below where possible
SKIP = {'cd', 'source', 'export', 'mkdir'}


def _scripts() -> dict[str, str]:
    """The package's console scripts: name -> ``module:function``."""
    eps = importlib.metadata.entry_points(group='console_scripts')
    return {ep.name: ep.value for ep in eps if ep.value.startswith('origami_ros.')}


SCRIPTS = _scripts()


def _all_commands() -> list[tuple[str, list[str]]]:
    return [(p.relative_to(ROOT).as_posix(), argv) for p in PAGES
            for argv in shell_commands(p.read_text())]


COMMANDS = _all_commands()


class _Parsed(Exception):
    """Raised instead of running the command once its arguments parsed."""


def parse_only(main, argv: list[str], monkeypatch) -> None:
    """Call ``main(argv)`` up to its ``parse_args``; fail with argparse's message if it refuses."""
    real = argparse.ArgumentParser.parse_args

    def parse_args(self, args=None, namespace=None):
        real(self, args, namespace)
        raise _Parsed

    monkeypatch.setattr(argparse.ArgumentParser, 'parse_args', parse_args)
    monkeypatch.setattr(sys, 'argv', ['prog', *argv])
    try:
        main(argv)
    except _Parsed:
        return
    except SystemExit as e:
        pytest.fail(f'arguments refused (exit {e.code}): {shlex.join(argv)}')
    pytest.fail(f'{main.__module__}.main returned without parsing arguments')


def _main_of_file(path: Path):
    spec = importlib.util.spec_from_file_location(f'_doc_{path.stem}', path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.main


def check_ros_args(node: str, args: list[str]) -> None:
    """``--ros-args -p name:=value -r ...``: every parameter exists and its value is allowed."""
    assert node in ALL_NODES, f'{node} is not a node of the package'
    schema = {d.name: d for d in load_schema(node)}
    assert not args or args[0] == '--ros-args', f'{node} takes only --ros-args: {args}'
    rest = args[1:]
    while rest:
        flag, value, *rest = rest
        assert flag in ('-p', '-r', '--log-level'), f'{node}: unknown ROS argument {flag}'
        if flag == '-p':
            name, _, raw = value.partition(':=')
            assert name in schema, f'{node} has no parameter {name!r}'
            err = schema[name].check(yaml.safe_load(raw))
            assert err is None, f'{node} -p {value}: {err}'


@pytest.mark.parametrize(('page', 'argv'), COMMANDS,
                         ids=[f'{p}:{shlex.join(a)[:60]}' for p, a in COMMANDS])
def test_documented_command_parses(page, argv, monkeypatch):
    prog, args = argv[0], argv[1:]
    if prog in SKIP:
        return
    if prog == 'make':
        r = subprocess.run(['make', '-n', *args], cwd=ROOT, capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0, f'make {args}: {r.stderr}'
    elif prog in ALL_NODES:
        check_ros_args(prog, args)
    elif prog in SCRIPTS:
        module, func = SCRIPTS[prog].split(':')
        parse_only(getattr(importlib.import_module(module), func), args, monkeypatch)
    elif prog in ('python', 'python3'):
        if args[0] == '-m':
            parse_only(importlib.import_module(args[1]).main, args[2:], monkeypatch)
        else:
            script = ROOT / args[0]
            assert script.is_file(), f'{page}: no such script {args[0]}'
            parse_only(_main_of_file(script), args[1:], monkeypatch)
    elif prog == 'ros2' and args[:1] == ['run']:
        assert args[1] == 'origami_ros', args
        check_ros_args(args[2], args[3:])
    elif prog == 'ros2' and args[:1] == ['launch']:
        assert (ROOT / 'launch' / args[2]).is_file(), args
    elif prog == 'ray':                      # Ray's own CLI (docs/learning.md's cluster)
        assert Path(sys.executable).with_name('ray').is_file(), 'ray is not installed here'
        assert args[:1] in (['start'], ['stop'], ['status']), f'{page}: ray {args}'
    elif prog in NOT_HERE:
        return
    else:
        pytest.fail(f'{page}: unknown command {prog!r} (teach test_readme.py how to check it)')


def test_readme_commands_come_first_and_are_checked():
    """The two commands open the README, and its blocks hold something to check."""
    text = README.read_text()
    assert text.index('make demo') < text.index('## Install')
    progs = {a[0] for p, a in COMMANDS if p == 'README.md'}
    assert {'make', 'origami-reach', 'origami-bringup', 'origami-train'} <= progs


PATH_RE = re.compile(r'`((?:origami_ros|config|checkpoints|docs|test|tools|benchmarks|launch)'
                     r'/[^`\s*<>{}]*)`')
LINK_RE = re.compile(r'\]\(([^)#\s]+)(#[^)]*)?\)')


@pytest.mark.parametrize('page', PAGES, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_paths_and_links_exist(page):
    """Files named in backticks and relative links exist (a move or rename must update them)."""
    text = page.read_text()
    missing = []
    for m in PATH_RE.finditer(text):
        rel = m.group(1).rstrip('.,;:')
        if re.search(r'-v\d+$', rel):
            continue                                 # a Gymnasium id, not a file
        if not (ROOT / rel).exists():
            missing.append(rel)
    for m in LINK_RE.finditer(text):
        target = m.group(1)
        if re.match(r'[a-z]+:', target):
            continue
        if not (page.parent / target).exists():
            missing.append(f'link {target}')
    assert not missing, f'{page.relative_to(ROOT)} names what does not exist: {missing}'


@pytest.mark.parametrize('node', ALL_NODES)
def test_parameter_table_is_generated_from_the_schema(node):
    """docs/ros.md's table is exactly what tools/param_tables.py prints from the YAML file."""
    section = (DOCS / 'ros.md').read_text().split(f'#### `{node}` parameters', 1)
    assert len(section) == 2, f'docs/ros.md has no parameter table for {node}'
    table = section[1].strip().split('\n\n', 1)[0].strip()
    assert table == param_tables.table(node), \
        f'the table of {node} is out of date: run python tools/param_tables.py --write docs/ros.md'


def test_the_checks_catch_what_they_are_for(monkeypatch):
    """A renamed flag, an unknown parameter and a bad value are caught, not passed."""
    with pytest.raises(pytest.fail.Exception, match='refused'):
        parse_only(importlib.import_module('origami_ros.cli.reach').main,
                   ['--task', 'reach', '--gaol=-55,5,45'], monkeypatch)
    with pytest.raises(AssertionError, match='no parameter'):
        check_ros_args('sim_node', ['--ros-args', '-p', 'taux:=0.5'])
    with pytest.raises(AssertionError, match='tau'):
        check_ros_args('sim_node', ['--ros-args', '-p', 'tau:=-1.0'])
    block = '```bash\nA=1 .venv/bin/origami-reach --task x \\\n  --json  # c\n```\n'
    cmds = list(shell_commands(block))
    assert cmds == [['origami-reach', '--task', 'x', '--json']]
