"""Every node's ``main()``: :func:`run_node` (signals, start-up errors, teardown) (rclpy glue).

Clean exit 0 on SIGINT (once or several times) and SIGTERM
(:class:`~origami_ros.node_support.process.ShutdownFlag`), a one-line error (exit status 2) for
a configuration error found at start-up
(:class:`~origami_ros.node_support.process.StartupError`).

The executor is the node's ``run_node(default_executor=...)``: rclpy's ``SingleThreadedExecutor``
(``single``) or its C++ ``EventsExecutor`` (``events``, ``sim_node``'s: a quarter less CPU per
pose and lower latency in ``benchmarks/bench_ros.py --ab-executor single``, docs/ros.md, *ROS
speed*). ``ORIGAMI_EXECUTOR=single|events`` in the environment overrides it for any node.
"""
from __future__ import annotations

import os
import signal
import sys
import traceback
from collections.abc import Callable

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from origami_ros.node_support.parameter_schema import ParamError
from origami_ros.node_support.process import ShutdownFlag, StartupError
from origami_ros.node_support.throttled_log import ThrottledLogger

__all__ = ['run_node', 'spin_until_shutdown', 'make_executor', 'EXECUTORS']

#: ``ORIGAMI_EXECUTOR`` values
EXECUTORS = ('single', 'events')


def make_executor(context: object = None, kind: str | None = None,
                  default: str = 'single') -> object:
    """The node's executor: ``kind``, else ``$ORIGAMI_EXECUTOR``, else ``default``.

    Raises:
        ValueError: an unknown kind (named, with the ones there are).
    """
    kind = (kind if kind is not None else os.environ.get('ORIGAMI_EXECUTOR', '')) or default
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    if kind == 'events':
        from rclpy.experimental.events_executor import EventsExecutor  # noqa: PLC0415

        return EventsExecutor(context=context)
    raise ValueError(f'ORIGAMI_EXECUTOR = {kind!r} refused: must be one of {", ".join(EXECUTORS)}')


def spin_until_shutdown(node: Node, flag: ShutdownFlag, executor: object = None,
                        period: float = 0.1) -> None:
    """Spin ``node`` until ``flag`` is set or the context shuts down.

    An exception escaping a callback is logged (type, message and the innermost frame) and the
    node keeps running: a node never dies of what a callback met.

    Args:
        node: the node.
        flag: the shutdown flag (set by SIGINT / SIGTERM).
        executor: the executor (default: :func:`make_executor`'s).
        period: longest wait per spin, s (the signal latency).
    """
    ex = executor or make_executor(node.context)
    ex.add_node(node)
    log = ThrottledLogger(node.get_logger(), 2.0)
    while not flag and node.context.ok():
        try:
            ex.spin_once(timeout_sec=period)
        except (KeyboardInterrupt, ExternalShutdownException):
            break
        except Exception as e:
            where = traceback.extract_tb(e.__traceback__)[-1]
            log.error(f'callback/{type(e).__name__}',
                      f'a callback failed ({type(e).__name__}: {e}, at {where.filename}:'
                      f'{where.lineno}); the node keeps running')
    ex.remove_node(node)


def run_node(node_cls: Callable[..., Node], args: list[str] | None = None,
             default_executor: str = 'single', **node_kwargs: object) -> int:
    """Run one node until SIGINT / SIGTERM; the body of every node's ``main()``.

    Signals only set a :class:`ShutdownFlag`; the node is then destroyed (nodes finish files in
    ``destroy_node``) while the context is still valid, and rclpy is shut down. Further signals
    during that are ignored. A :class:`StartupError` or refused override while constructing the
    node is printed as one ``[ERROR]`` line.

    Args:
        node_cls: the node class.
        args: command line (default ``sys.argv``).
        default_executor: the executor unless ``ORIGAMI_EXECUTOR`` says (:data:`EXECUTORS`).
        **node_kwargs: passed to ``node_cls``.

    Returns:
        The exit status: 0 after a clean shutdown, 2 on a start-up configuration error.
    """
    flag = ShutdownFlag().install()
    rclpy.init(args=sys.argv if args is None else args,
               signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        name = getattr(node_cls, 'NODE_NAME', getattr(node_cls, '__name__', 'node'))
        try:
            executor = make_executor(default=default_executor)
        except ValueError as e:
            print(f'[ERROR] [{name}]: {e}', file=sys.stderr, flush=True)
            return 2
        try:
            node = node_cls(**node_kwargs)
        except (StartupError, ParamError, ParameterException) as e:
            print(f'[ERROR] [{name}]: {e}', file=sys.stderr, flush=True)
            return 2
        spin_until_shutdown(node, flag, executor)
    except KeyboardInterrupt:       # a signal before the handlers were installed
        pass
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):     # nothing interrupts the teardown
            try:
                signal.signal(sig, signal.SIG_IGN)
            except (ValueError, OSError):  # pragma: no cover - not the main thread
                pass
        if node is not None:
            try:
                node.destroy_node()
            except Exception as e:  # pragma: no cover - best effort during shutdown
                print(f'[WARN] destroy_node failed: {e}', file=sys.stderr, flush=True)
        rclpy.try_shutdown()
    return 0
