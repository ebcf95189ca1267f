#!/usr/bin/env python3
"""``hardware_node`` with its device period timed by stage (``bench_ros.py --emulated-samples``).

    ORIGAMI_STAGE_TIMES=out.json python benchmarks/_hw_stage_probe.py --ros-args ...

Runs the node unchanged (``origami_ros.nodes.hardware_node.main``) with timers wrapped around
the methods of one device period: ``HardwareNode._tick`` (the whole period), within it
``HardwareArm.command`` (the sync write of a new command), ``HardwareArm.step``, within that
``_read_servos`` (one group sync read over the pty), ``_heaters`` (the heater board's SET and
its STATE reply), ``_estimate`` (the model at the measured state: ``StateEstimator.update``,
timed too, is its solve) and ``HardwareNode._publish`` (the messages). At exit it writes the
durations (ms) of every call, by stage, to ``$ORIGAMI_STAGE_TIMES``. Wrapping costs ~1 us a
call; nothing else changes.
"""
from __future__ import annotations

import atexit
import functools
import json
import os
import time
from pathlib import Path

from origami_ros.hardware.arm import HardwareArm
from origami_ros.hardware.estimator import StateEstimator
from origami_ros.nodes import hardware_node

TIMES: dict[str, list[float]] = {}


def _wrap(cls: type, name: str, label: str) -> None:
    orig = getattr(cls, name)
    out = TIMES.setdefault(label, [])

    @functools.wraps(orig)
    def timed(*a: object, **k: object) -> object:
        t0 = time.perf_counter()
        try:
            return orig(*a, **k)
        finally:
            out.append((time.perf_counter() - t0) * 1e3)

    setattr(cls, name, timed)


for _cls, _name, _label in ((hardware_node.HardwareNode, '_tick', 'period'),
                            (HardwareArm, 'command', 'command_write'),
                            (HardwareArm, 'step', 'arm_step'),
                            (HardwareArm, '_read_servos', 'servo_read'),
                            (HardwareArm, '_heaters', 'heater_board'),
                            (HardwareArm, '_estimate', 'estimate'),
                            (StateEstimator, 'update', 'estimate_solve'),
                            (hardware_node.HardwareNode, '_publish', 'publish')):
    _wrap(_cls, _name, _label)


@atexit.register
def _dump() -> None:
    path = os.environ.get('ORIGAMI_STAGE_TIMES')
    if path:
        tmp = Path(path + '.tmp')
        tmp.write_text(json.dumps(TIMES))
        tmp.replace(path)


if __name__ == '__main__':
    raise SystemExit(hardware_node.main())
