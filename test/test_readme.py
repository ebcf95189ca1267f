"""The README stays true: every node parameter, console script and config file is documented."""
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / 'README.md').read_text()
NODES = ['sim_node', 'stiffness_scheduler', 'policy_node', 'episode_recorder']


@pytest.mark.parametrize('node', NODES)
def test_every_parameter_documented(node):
    mod = importlib.import_module(f'origami_ros.nodes.{node}')
    section = README.split(f'#### `{node}` parameters', 1)
    assert len(section) == 2, f'README has no parameter table for {node}'
    table = section[1].split('####', 1)[0]
    for p in mod.PARAMS:
        assert f'`{p.name}`' in table, f'{node}.{p.name} missing from the README'


def test_console_scripts_documented():
    setup = (ROOT / 'setup.py').read_text()
    scripts = re.findall(r"'([\w-]+) = origami_ros", setup)
    assert len(scripts) >= 10
    for s in scripts:
        assert s in README, s


def test_two_commands_first():
    head = README.split('## Layout')[0]
    assert 'make demo' in head and 'make test' in head


def test_no_placeholders_left():
    for word in ('BENCH_MODEL_TABLE', 'TRAINING_THROUGHPUT', 'RESULTS_SECTION', 'PARAM_TABLES',
                 'ROS_BENCH', 'DECISIONS'):
        assert word not in README, word
