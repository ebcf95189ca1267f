"""The nodes' executor choice (``ORIGAMI_EXECUTOR``, ``nodes/runner.make_executor``)."""
from __future__ import annotations

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from origami_ros.nodes.runner import EXECUTORS, make_executor


def test_the_default_executor_and_the_environment_override(monkeypatch):
    monkeypatch.delenv('ORIGAMI_EXECUTOR', raising=False)
    ctx = rclpy.Context()
    ctx.init(domain_id=155)
    try:
        assert isinstance(make_executor(ctx), SingleThreadedExecutor)
        ex = make_executor(ctx, default='events')             # sim_node's
        assert not isinstance(ex, SingleThreadedExecutor)
        assert callable(ex.spin_once) and callable(ex.add_node)
        monkeypatch.setenv('ORIGAMI_EXECUTOR', 'single')      # the environment overrides it
        assert isinstance(make_executor(ctx, default='events'), SingleThreadedExecutor)
    finally:
        ctx.try_shutdown()


def test_an_unknown_executor_is_refused_by_name(monkeypatch):
    monkeypatch.setenv('ORIGAMI_EXECUTOR', 'multi')
    with pytest.raises(ValueError, match="'multi' refused: must be one of single, events"):
        make_executor()
    assert EXECUTORS == ('single', 'events')
