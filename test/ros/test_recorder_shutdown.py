"""episode_recorder loses nothing already received on SIGINT (issue 23), through real processes.

A burst of messages is published far faster than a Python executor takes them, and SIGINT is sent
the moment DDS has acknowledged every one (reliable: each is in the recorder's subscription
history). The finished file must hold every message published, in order. Before the recorder
drained its subscriptions at shutdown, the messages the executor had not taken yet were lost
(the issue saw 728 messages, 3.6 s of every topic, go missing).
"""
from __future__ import annotations

import signal

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int32

from ros_helpers import read_bag

REC = 'origami_ros.nodes.episode_recorder'
TOPICS = [f'/burst_{k}' for k in range(10)]
N = 90          # per topic: within the recorder's history depth (100), so DDS keeps them all


def test_sigint_keeps_every_message_received(node_process, test_node, tmp_path):
    tn = test_node
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=N,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    pubs = [tn.publisher(Int32, t, qos) for t in TOPICS]
    rec = node_process(REC, params={'output_dir': str(tmp_path), 'topics': TOPICS,
                                    'scene': False, 'discovery_period': 0.1})
    assert rec.wait_for_output(f'recording {TOPICS[-1]}', 60, tn.executor), rec.output()
    assert tn.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs), 30)
    tn.spin_for(0.5)
    for i in range(N):
        for p in pubs:
            p.publish(Int32(data=i))
    for p in pubs:                  # every message is in the recorder's subscription history
        assert p.wait_for_all_acked(Duration(seconds=30))
    rec.send_signal(signal.SIGINT)
    assert rec.wait(60) == 0, rec.output()[-3000:]
    assert 'Traceback' not in rec.output()
    path, = tmp_path.glob('*.mcap')
    msgs, _, _ = read_bag(path)
    lost = {t: N - len(msgs.get(t, [])) for t in TOPICS}
    n_lost = sum(lost.values())
    assert n_lost == 0, f'{n_lost} of {N * len(TOPICS)} received messages lost: {lost}'
    for t in TOPICS:
        assert [m.data for _, m in msgs[t]] == list(range(N))
