"""``origami-bringup --backend``: which node is the arm, the emulated bench, fault runs.

* ``sim`` (default): ``sim_node``; ``mock``: ``mock_arm``; ``hardware``: ``hardware_node`` on the
  ports given (``--port``, ``--heater-port``) with the arm file given (``--arm-config``): all
  three are required, nothing is opened otherwise; ``emulated``: ``hardware_node`` on the
  ``device_emulators`` process this starts (its pseudo-terminals in ``<out>/emulated``), with
  the emulated settings of ``config/bringup.yaml`` (``emulated``) merged into the hardware
  configuration, written to ``<out>/emulated/hardware.yaml``.
* A fault run (``--fault NAME --fault-at S``, emulated only): ``S`` seconds after the policy
  starts, the fault is injected into the emulators; the run reports ``fault_detected_s`` (from
  the injection to the detection), ``safe_state_s`` (from the detection to the safe state), and
  whether the recording names the fault (``/diagnostics`` ERROR and ``/arm_fault``).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import yaml

from origami_ros.hardware.faults import BY_NAME
from origami_ros.locate import config_dir

if TYPE_CHECKING:
    import numpy as np
    from rclpy.node import Node
    from std_msgs.msg import String

__all__ = ['BackendSetup', 'prepare', 'FaultRun', 'recorded_faults', 'BACKEND_CHOICES']

BACKEND_CHOICES = ('sim', 'mock', 'emulated', 'hardware')
#: what every backend adds to the recording (docs/arm_contract.md)
CONTRACT_TOPICS = ['diagnostics', 'tip_source', 'arm_fault']


@dataclass
class BackendSetup:
    """The arm node's name and parameters, and the emulator process (if any)."""

    backend: str
    arm_name: str
    error: str = ''
    process: subprocess.Popen | None = None
    emulated_dir: str = ''
    info: dict = field(default_factory=dict)

    def close(self) -> None:
        """Close the port(s) and stop what this object started."""
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.process.kill()

    @property
    def emulator_alive(self) -> bool | None:
        """Whether the emulators' process still runs (None: there is none)."""
        return None if self.process is None else self.process.poll() is None


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in (over or {}).items():
        out[k] = _merge(out.get(k) or {}, v) if isinstance(v, dict) else v
    return out


def prepare(backend: str, params: dict, out: str, namespace: str, settings: dict,
            arm_config: str | None = None, servo_port: str | None = None,
            heater_port: str | None = None,
            log: Callable[[str], None] = print) -> BackendSetup:
    """Choose the arm node and fill its parameters (``params`` is changed in place).

    Args:
        backend: one of :data:`BACKEND_CHOICES`.
        params: ``{node: {param: value}}`` of the bringup (``sim_node``'s are the template).
        out: the run's output directory.
        namespace: the nodes' namespace ('' or ``/arm1``).
        settings: ``config/bringup.yaml``'s ``bringup`` block (its ``emulated`` entry).
        arm_config: the arm file (required for ``hardware``; default nominal for
            ``emulated``).
        servo_port: the Dynamixel bus's port (``hardware`` only).
        heater_port: the heater board's port (``hardware`` only).
        log: progress lines.

    Returns:
        The setup; ``error`` set (exit status 2) when it cannot be done.
    """
    if backend not in BACKEND_CHOICES:
        return BackendSetup(backend, '', error=f'--backend {backend!r}: choose one of '
                                                f'{", ".join(BACKEND_CHOICES)}')
    sim = params.get('sim_node', {})
    if backend == 'sim':
        return BackendSetup(backend, 'sim_node')
    common = {k: sim[k] for k in ('n_modules', 'rate_hz', 'frame_id', 'task',
                                  'max_command_step') if k in sim}
    if backend == 'mock':
        params['mock_arm'] = {k: v for k, v in common.items() if k != 'task'}
        return BackendSetup(backend, 'mock_arm')
    if backend == 'hardware':
        missing = [f for f, v in (('--port', servo_port), ('--heater-port', heater_port),
                                  ('--arm-config', arm_config)) if not v]
        if missing:
            return BackendSetup(backend, 'hardware_node', error=(
                f'--backend hardware needs {", ".join(missing)}: nothing touches hardware '
                f'without explicit ports and an arm file'))
        params['hardware_node'] = {**common, 'arm_config': str(Path(arm_config).resolve()),
                                   'servo_port': servo_port, 'heater_port': heater_port}
        return BackendSetup(backend, 'hardware_node')
    return _prepare_emulated(params, common, out, namespace, settings, arm_config, log)


def _prepare_emulated(params: dict, common: dict, out: str, namespace: str, settings: dict,
                      arm_config: str | None, log: Callable[[str], None]) -> BackendSetup:
    """``emulated``: the bench in its own process, the hardware backend on its ports."""
    backend = 'emulated'
    emu = settings.get('emulated') or {}
    d = Path(out) / 'emulated'
    d.mkdir(parents=True, exist_ok=True)
    base = yaml.safe_load((config_dir() / 'hardware.yaml').read_text()) or {}
    hw_path = d / 'hardware.yaml'
    hw_path.write_text(yaml.safe_dump(_merge(base, emu.get('hardware') or {}), sort_keys=False))
    arm = str(Path(arm_config).resolve()) if arm_config else ''
    for link in ('servo_bus', 'heater_board'):
        try:
            (d / link).unlink()
        except FileNotFoundError:
            pass
    cmd = [sys.executable, '-m', 'origami_ros.nodes.device_emulators', '--ros-args',
           '-p', f'directory:={d}', '-p', f'hardware_config:={hw_path}',
           '-p', f'tau:={float(emu.get("tau", 0.0))}']
    if arm:
        cmd += ['-p', f'arm_config:={arm}']
    if namespace:
        cmd += ['-r', f'__ns:={namespace}']
    log(f'starting the emulated devices ({d})')
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL,
                            stderr=open(d / 'device_emulators.log', 'w'),
                            env={**os.environ, 'NUMBA_NUM_THREADS': '1'})
    setup = BackendSetup(backend, 'hardware_node', process=proc, emulated_dir=str(d))
    deadline = time.monotonic() + float(emu.get('start_timeout_s', 120.0))
    while not ((d / 'servo_bus').exists() and (d / 'heater_board').exists()):
        if proc.poll() is not None or time.monotonic() > deadline:
            setup.close()
            setup.error = (f'the device emulators did not start (see '
                           f'{d / "device_emulators.log"})')
            return setup
        time.sleep(0.05)
    params['hardware_node'] = {**common, 'arm_config': arm or str(config_dir() / 'arm' /
                                                                  'nominal.yaml'),
                               'hardware_config': str(hw_path),
                               'servo_port': str(d / 'servo_bus'),
                               'heater_port': str(d / 'heater_board'),
                               **(emu.get('hardware_node') or {})}
    return setup


def recorder_topics(default: list[str]) -> list[str]:
    """The recorder's topics with the arm contract's additions."""
    return list(default) + [t for t in CONTRACT_TOPICS if t not in default]


class FaultRun:
    """Inject ``fault`` ``at`` seconds after :meth:`start`; watch the hardware node react."""

    def __init__(self, fault: str, at: float, client_node: Node, hw_node: Node,
                 log: Callable[[str], None] = print):
        from std_msgs.msg import String  # noqa: PLC0415

        from origami_ros.nodes.common import QOS_DEFAULT, QOS_LATCHED  # noqa: PLC0415

        self.spec = BY_NAME[fault]
        self.fault, self.at = fault, float(at)
        self.hw = hw_node
        self.log = log
        self.pub = client_node.create_publisher(String, 'emulator/inject', QOS_DEFAULT)
        self.injected: dict | None = None
        self._String = String
        client_node.create_subscription(String, 'emulator/injected', self._on_injected,
                                        QOS_LATCHED)
        self.t0: float | None = None
        self.sent = False

    def _on_injected(self, msg: String) -> None:
        d = json.loads(msg.data)
        if d.get('fault') == self.fault:
            self.injected = d

    def start(self) -> None:
        """The policy episode started now: the injection is timed from here."""
        self.t0 = time.monotonic()

    def tick(self) -> None:
        """Inject when the time has come (call it while spinning)."""
        if self.t0 is None or self.sent:
            return
        if time.monotonic() - self.t0 >= self.at and self.pub.get_subscription_count() > 0:
            self.pub.publish(self._String(data=self.fault))
            self.sent = True
            self.log(f'fault {self.fault} injected ({self.spec.row})')

    @property
    def settled(self) -> bool:
        """Detected and (where the fault calls for it) the safe state reached."""
        sup = self.hw.arm.supervisor
        if not self.spec.safe_state:
            return self.hw.arm.tracker_stale_wall is not None
        return sup.safe

    def result(self) -> dict:
        """What the run measured (``fault_detected_s``, ``safe_state_s``, ...)."""
        sup = self.hw.arm.supervisor
        out = {'fault': self.fault, 'fault_row': self.spec.row, 'injected': self.injected}
        inj = (self.injected or {}).get('wall')
        ev = sup.active
        if not self.spec.safe_state:
            det = self.hw.arm.tracker_stale_wall
            out.update(fault_detected_s=None if det is None or inj is None else
                       round(det - inj, 4), safe_state_s=None, warn_only=True,
                       detected_as='tracker stale: WARN, the model estimate took over')
            return out
        hist = sup.history[-1] if sup.history else {}
        out.update(detected_as=ev.name if ev else hist.get('fault'),
                   detail=ev.detail if ev else hist.get('detail'),
                   fault_detected_s=None if ev is None or inj is None else round(ev.wall - inj, 4),
                   safe_state_s=None if not sup.safe else round(sup.safe_t - ev.t, 4),
                   heaters=sup.heaters, tendons=sup.tendons, comm=self.spec.comm)
        return out


def recorded_faults(path: str | os.PathLike) -> dict:
    """What a recording says about faults: ``/diagnostics`` ERROR names, ``/arm_fault`` texts."""
    from rosbags.highlevel import AnyReader  # noqa: PLC0415

    errors, arm_faults, diag = set(), [], 0
    sources = {}
    with AnyReader([Path(path)]) as r:
        for c, _, raw in r.messages():
            if c.topic.endswith('/diagnostics'):
                diag += 1
                m = r.deserialize(raw, c.msgtype)
                for s in m.status:
                    lvl = s.level[0] if isinstance(s.level, (bytes, bytearray)) else int(s.level)
                    if lvl == 2 and s.name == 'arm: safety':
                        vals = {kv.key: kv.value for kv in s.values}
                        errors.add(vals.get('fault', ''))
            elif c.topic.endswith('/arm_fault'):
                arm_faults.append(r.deserialize(raw, c.msgtype).data)
            elif c.topic.endswith('/tip_source'):
                src = r.deserialize(raw, c.msgtype).data
                sources[src] = sources.get(src, 0) + 1
    return {'diagnostics_messages': diag, 'diagnostics_errors': sorted(e for e in errors if e),
            'arm_fault': [a for a in arm_faults if a], 'tip_sources': sources}


def arm_tip_mm(node: Node) -> np.ndarray:
    """The arm node's own idea of the tip now (mm): the simulator's, the estimate's, the mock's."""
    import numpy as np  # noqa: PLC0415

    from origami_ros.nodes.sim_node import SimNode  # noqa: PLC0415 - rclpy: the node runs

    if isinstance(node, SimNode):     # (sim_node has an ``arm`` too: its arm file, or None)
        return np.asarray(node.eq.tip_position, float)
    if hasattr(node, 'tip_T'):                            # mock_arm
        return np.asarray(node.tip_T[:3, 3], float)
    s = node.arm.state                                    # hardware_node
    return np.asarray(s.tip_mm if s is not None else np.full(3, np.nan), float)


def emulated_hardware_dict(path: str | os.PathLike | None = None) -> dict:
    """``config/hardware.yaml`` (or ``path``) with ``config/bringup.yaml``'s emulated settings."""
    base = yaml.safe_load(Path(path or config_dir() / 'hardware.yaml').read_text()) or {}
    b = yaml.safe_load((config_dir() / 'bringup.yaml').read_text()) or {}
    emu = ((b.get('bringup') or {}).get('emulated') or {}).get('hardware') or {}
    return _merge(base, emu)
