"""The README's console scripts start, and its "a goal by command line" quick-start works.

The command is taken from the README itself and run from an empty directory outside the
repository, through the installed console script: the package must find its configuration and
the shipped any-goal checkpoint from any working directory. What it prints is checked against
the files it wrote and against the goal it was given, not against stored output. Every console
script the README names prints its help from its installed entry point.
"""
from __future__ import annotations

import importlib.metadata
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from doc_helpers import shell_commands

from origami_ros.nodes import NODES, OPTIONAL_NODES
from origami_ros.recording import read_metadata

ROOT = Path(__file__).resolve().parents[2]
README_COMMANDS = list(shell_commands((ROOT / 'README.md').read_text()))
ALL_NODES = (*NODES, *OPTIONAL_NODES)
SCRIPTS = {ep.name for ep in importlib.metadata.entry_points(group='console_scripts')
           if ep.value.startswith('origami_ros.')}


def _readme_command(prog: str) -> list[str]:
    cmds = [a for a in README_COMMANDS if a[0] == prog]
    assert len(cmds) == 1, f'the README should have one {prog} quick-start: {cmds}'
    return cmds[0]


def test_the_goal_by_command_line_quickstart_runs_as_written(tmp_path):
    argv = _readme_command('origami-reach')
    run = tmp_path / 'elsewhere'
    run.mkdir()
    exe = Path(sys.executable).parent / argv[0]
    env = dict(os.environ, OMP_NUM_THREADS='1', NUMBA_NUM_THREADS='1')
    env.pop('PYTHONPATH', None)
    r = subprocess.run([str(exe), *argv[1:]], cwd=run, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    i = next(k for k, a in enumerate(argv) if a.startswith('--goal'))
    # --goal=x,y,z or --goal x,y,z
    text = argv[i].split('=', 1)[1] if '=' in argv[i] else argv[i + 1]
    goal = [float(x) for x in text.split(',')]
    assert out['feasible'] and out['success'] and not out['collided']
    np.testing.assert_allclose(out['goal_mm'], goal)
    dist = np.linalg.norm(np.subtract(out['final_tip_mm'], goal))
    assert abs(dist - out['final_distance_mm']) < 2e-3 and dist < 3.0   # printed rounded
    for flag in ('--plot', '--mcap'):
        path = run / argv[argv.index(flag) + 1]
        assert path.is_file() and path.stat().st_size > 0, path
    meta = read_metadata(run / argv[argv.index('--mcap') + 1])
    assert meta, 'the episode file has no metadata'


def test_readme_console_scripts_start():
    """Every console script the README names starts from its entry point and prints its help."""
    names = sorted({a[0] for a in README_COMMANDS} & set(SCRIPTS) - set(ALL_NODES))
    bindir = Path(sys.executable).parent
    procs = {n: subprocess.Popen([str(bindir / n), '--help'], stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, text=True, cwd='/',
                                 env=dict(os.environ, OMP_NUM_THREADS='1'))
             for n in names}
    for n, p in procs.items():
        out, _ = p.communicate(timeout=120)
        assert p.returncode == 0 and f'usage: {n}' in out, out[-2000:]
    for n in {a[0] for a in README_COMMANDS} & set(ALL_NODES):
        assert (bindir / n).is_file(), n
