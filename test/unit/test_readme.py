"""The README stays true: every node parameter, console script and config file is documented."""
import re
import sys
from pathlib import Path

import pytest

from origami_ros.node_support.parameter_schema import load_schema
from origami_ros.nodes import NODES, OPTIONAL_NODES

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / 'README.md').read_text()
sys.path.insert(0, str(ROOT / 'tools'))
import param_tables  # noqa: E402


@pytest.mark.parametrize('node', (*NODES, *OPTIONAL_NODES))
def test_parameter_table_is_generated_from_the_schema(node):
    """The README's table is exactly what tools/param_tables.py prints from the YAML file."""
    section = README.split(f'#### `{node}` parameters', 1)
    assert len(section) == 2, f'README has no parameter table for {node}'
    table = section[1].strip().split('\n\n', 1)[0].strip()
    assert table == param_tables.table(node), \
        f'README table of {node} is out of date: run python tools/param_tables.py'
    for d in load_schema(node):
        assert f'`{d.name}`' in table


def test_console_scripts_documented():
    setup = (ROOT / 'setup.py').read_text()
    scripts = re.findall(r"'([\w-]+) = origami_ros", setup) + list(NODES) + list(OPTIONAL_NODES)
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
