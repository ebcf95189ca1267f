"""Every node exits 0, without a traceback, on every signal.

SIGINT, two SIGINTs 50 ms apart (a terminal's Ctrl-C plus the one ``ros2 launch`` forwards), and
SIGTERM.

Each node runs as three real processes (one per way of stopping it), started together; once
each publishes, the signal is sent and the exit status and output are checked.
"""
from __future__ import annotations

import signal
import time

import pytest

from origami_ros.nodes import NODES

from ros_helpers import shipped_checkpoint, small_checkpoint

WAYS = {
    'sigint': [signal.SIGINT],
    'sigint_twice': [signal.SIGINT, signal.SIGINT],
    'sigterm': [signal.SIGTERM],
}
BAD = ('Traceback', "context is invalid", 'RCLError', 'KeyboardInterrupt', 'ExternalShutdown')


def _params(node: str, tmp_path) -> dict:
    return {
        'sim_node': {'rate_hz': 100.0, 'marker_rate_hz': 50.0},   # busy timers
        'stiffness_scheduler': {'target_stiffness': [1.0], 'rate_hz': 100.0,
                                'republish_period': 0.01},
        'policy_node': {'checkpoint': str(shipped_checkpoint() or small_checkpoint()),
                        'rate_hz': 100.0},
        'episode_recorder': {'output_dir': str(tmp_path), 'flush_period': 0.05},
    }[node]


@pytest.mark.parametrize('node', NODES)
def test_node_exits_cleanly_on_every_signal(node, node_process, tmp_path):
    procs = {way: node_process(f'origami_ros.nodes.{node}', params=_params(node, tmp_path / way))
             for way in WAYS}
    ready = {'sim_node': 'ready', 'stiffness_scheduler': 'new target stiffness',
             'policy_node': 'waiting for', 'episode_recorder': 'episode started'}[node]
    for way, p in procs.items():
        assert p.wait_for_output(ready, 120), f'{node} ({way}) did not start:\n{p.output()}'
    time.sleep(0.5)                       # timers and publishers busy
    for way, p in procs.items():
        for i, sig in enumerate(WAYS[way]):
            if i:
                time.sleep(0.05)
            p.send_signal(sig)
    for way, p in procs.items():
        rc = p.wait(30)
        out = p.output()
        assert rc == 0, f'{node} exited {rc} on {way}:\n{out[-3000:]}'
        for bad in BAD:
            assert bad not in out, f'{node} printed {bad!r} on {way}:\n{out[-3000:]}'
    if node == 'episode_recorder':        # and finished its file properly each time
        for way in WAYS:
            files = list((tmp_path / way).glob('*.mcap'))
            assert len(files) == 1 and not list((tmp_path / way).glob('*.partial')), way
