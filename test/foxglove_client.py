"""A minimal client of the Foxglove WebSocket protocol for the tests (not the SDK).

Speaks the protocol with the ``websockets`` library (subprotocol ``foxglove.sdk.v1``, the one the
SDK's server tests use): reads ``serverInfo`` and ``advertise``, sends ``subscribe``, and decodes
the binary message-data frames (opcode 1, uint32 subscription id, uint64 log time, payload)
itself: protobuf with ``google.protobuf`` from the schema the server advertised, JSON with
``json``.
"""
from __future__ import annotations

import base64
import json
import struct
import time

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOL = 'foxglove.sdk.v1'


def _pb_class(channel: dict):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel['schema']))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel['schemaName']))


class FoxgloveClient:
    """A minimal Foxglove WebSocket protocol client (control JSON + binary message data)."""

    def __init__(self, ws):
        self.ws = ws
        self.server_info = None
        self.channels: dict[str, dict] = {}
        self.subs: dict[int, dict] = {}

    def read_control(self, until, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while not until() and time.monotonic() < deadline:
            msg = self.ws.recv(timeout=max(0.01, deadline - time.monotonic()))
            if isinstance(msg, str):
                self._control(json.loads(msg))

    def _control(self, m: dict) -> None:
        if m['op'] == 'serverInfo':
            self.server_info = m
        elif m['op'] == 'advertise':
            for c in m['channels']:
                self.channels[c['topic']] = c

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for i, t in enumerate(topics):
            self.subs[i] = self.channels[t]
            subs.append({'id': i, 'channelId': self.channels[t]['id']})
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subs}))

    def messages(self, duration: float) -> dict[str, list]:
        """Decoded messages per topic received within ``duration`` s."""
        out: dict[str, list] = {c['topic']: [] for c in self.subs.values()}
        classes = {i: _pb_class(c) for i, c in self.subs.items() if c['encoding'] == 'protobuf'}
        deadline = time.monotonic() + duration
        while time.monotonic() < deadline:
            try:
                msg = self.ws.recv(timeout=max(0.01, deadline - time.monotonic()))
            except (TimeoutError, ConnectionClosed):   # closed: the server ended, keep what came
                break
            if isinstance(msg, str):
                self._control(json.loads(msg))
                continue
            op, sub, log_time = struct.unpack_from('<BIQ', msg)
            assert op == 1, f'unexpected binary opcode {op}'
            payload = msg[13:]
            ch = self.subs[sub]
            value = (classes[sub].FromString(payload) if sub in classes
                     else json.loads(payload))
            out[ch['topic']].append((log_time, value))
        return out



def connect_live(port: int):
    """A WebSocket connection to ``live_view`` with the Foxglove subprotocol (context manager)."""
    return connect(f'ws://127.0.0.1:{port}', subprotocols=[SUBPROTOCOL], open_timeout=10)
