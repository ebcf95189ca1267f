"""Shared pytest fixtures of the ROS tests (helpers in ``ros_helpers``).

* ``test_node``: a module-scoped :class:`ros_helpers.TestNode` on the module's own domain.
* ``node_process``: factory of :class:`ros_helpers.NodeProcess`; all stopped after the test.
* ``module_process``: the same, processes live for the whole module.

Every test module gets its own ``ROS_DOMAIN_ID`` (:func:`ros_helpers.module_domain_id`) with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
"""
from __future__ import annotations

import os

import pytest

from ros_helpers import NodeProcess, TestNode, module_domain_id


@pytest.fixture(scope='module')
def test_node(request):
    """A :class:`TestNode` shared by a test module, on the module's domain."""
    tn = TestNode(f'test_node_{os.getpid()}', domain_id=module_domain_id(request))
    yield tn
    tn.close()


def _process_factory(request):
    """Generator behind both fixtures: yields ``start(target, **kw)``, then stops them all."""
    procs: list[NodeProcess] = []
    dom = module_domain_id(request)

    def start(target, **kw) -> NodeProcess:
        kw.setdefault('domain_id', dom)
        p = NodeProcess(target, **kw).start()
        procs.append(p)
        return p
    yield start
    for p in procs:
        p.stop()


@pytest.fixture
def node_process(request):
    """Factory ``node_process(module_or_argv, params=..., ...)`` of :class:`NodeProcess`.

    Processes run on the module's domain; every one started is stopped at the end of the test.
    """
    yield from _process_factory(request)


@pytest.fixture(scope='module')
def module_process(request):
    """Like :func:`node_process`, but the processes live for the whole module.

    One node start shared by several tests.
    """
    yield from _process_factory(request)
