"""The test suite by kind: ``test/unit``, ``test/ros``, ``test/science``.

* ``unit``: pure and fast (no ROS communication, no training); ``make test-fast`` runs them.
* ``ros``: real node processes over DDS, colcon builds, the bringup.
* ``science``: training, evaluation, planning over many goals: the long ones.

Each test gets the marker of its folder (``pytest -m unit``, ``-m "not science"``). The shared
helper modules (``ros_helpers``, ``design_helpers``, ``reference_solver``, ``foxglove_client``)
stay in ``test/`` and are importable from every folder. ``pytest.importorskip`` of the package's
own modules is an error, not a skip: a missing ``origami_ros`` module is a broken package.
"""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
KINDS = {
    'unit': 'pure and fast: no ROS communication, no training (make test-fast)',
    'ros': 'real node processes over DDS, colcon builds, the bringup',
    'science': 'training, evaluation, planning over many goals: the long ones',
}

if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

_importorskip = pytest.importorskip


def _importorskip_not_own(modname: str, *args, **kwargs):
    """``pytest.importorskip``, except that the package's own modules must import."""
    if modname.split('.')[0] == 'origami_ros':
        return importlib.import_module(modname)
    return _importorskip(modname, *args, **kwargs)


pytest.importorskip = _importorskip_not_own


def pytest_configure(config: pytest.Config) -> None:
    """Register the three kinds as markers."""
    for kind, text in KINDS.items():
        config.addinivalue_line('markers', f'{kind}: {text}')


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every test with the kind of the folder it is in (a test outside them is an error)."""
    for item in items:
        path = Path(str(item.path)).resolve()
        if HERE not in path.parents:
            continue
        rel = path.relative_to(HERE)
        kind = rel.parts[0] if len(rel.parts) > 1 else None
        if kind not in KINDS:
            raise pytest.UsageError(f'{rel}: tests live in test/unit, test/ros or test/science')
        item.add_marker(getattr(pytest.mark, kind))
