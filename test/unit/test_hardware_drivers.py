"""The hardware side without ROS: wire protocols, drivers against the pty emulators, checks.

Independent expectations: ROBOTIS' published ping packet and the SDK's own CRC for Protocol 2.0,
the CRC-16/CCITT-FALSE check value for the heater protocol, the emulators' own physical state
(true zero, true pull, true tension) for the drivers, first-order-lag arithmetic for the heaters.
No test opens a real serial device: every port is a pseudo-terminal the test creates.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
import yaml
from dynamixel_sdk import PacketHandler

from origami_ros.hardware import dxl_table as T
from origami_ros.hardware import heater_protocol as hp
from origami_ros.hardware.config import HardwareConfig, load_hardware_config
from origami_ros.hardware.emulators import servo_bus as emu_sb
from origami_ros.hardware.emulators.rig import EmulatedRig
from origami_ros.hardware.faults import FAULTS, fault_help
from origami_ros.hardware.heater_board import HeaterBoard, HeaterCommError, HeaterMonitor
from origami_ros.hardware.servo_bus import ServoBus, ServoError, tendon_state
from origami_ros.locate import config_dir

# --------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------

def test_shipped_config_loads_and_bad_values_are_named():
    cfg = load_hardware_config()
    assert [t.id for t in cfg.servo_bus.tendons] == [1, 2, 3]
    assert cfg.servo_bus.port == '' and cfg.heater_board.port == ''   # nothing by default
    with pytest.raises(ValueError, match=r'servo_bus.tendons\[1\].direction must be \+1 or -1'):
        HardwareConfig.from_dict({'servo_bus': {'tendons': [{'id': 1}, {'id': 2, 'direction': 0},
                                                            {'id': 3}]}})
    with pytest.raises(ValueError, match='bus_watchdog_ms must be a multiple of 20'):
        HardwareConfig.from_dict({'servo_bus': {'bus_watchdog_ms': 110}})
    with pytest.raises(ValueError, match='heater_board.colour: unknown key'):
        HardwareConfig.from_dict({'heater_board': {'colour': 1}})
    with pytest.raises(ValueError, match='servo IDs must differ'):
        HardwareConfig.from_dict({'servo_bus': {'tendons': [{'id': 1}, {'id': 1}, {'id': 3}]}})


def test_a_partial_file_takes_the_shipped_values():
    """A key a bench's file leaves out is the shipped file's (the one place of the defaults)."""
    shipped = yaml.safe_load((config_dir() / 'hardware.yaml').read_text())
    cfg = HardwareConfig.from_dict({'servo_bus': {'baud': 57600, 'tendons': [
        {'id': 4}, {'id': 5, 'direction': -1}, {'id': 6}]}, 'homing': {'step_mm': 0.5}})
    sb = shipped['servo_bus']
    assert cfg.servo_bus.baud == 57600 and cfg.servo_bus.mode == sb['mode']
    assert cfg.servo_bus.bus_watchdog_ms == sb['bus_watchdog_ms']
    assert [t.id for t in cfg.servo_bus.tendons] == [4, 5, 6]
    assert [t.direction for t in cfg.servo_bus.tendons] == [sb['tendons'][0]['direction'], -1,
                                                            sb['tendons'][2]['direction']]
    assert [t.spool_radius_mm for t in cfg.servo_bus.tendons] == \
        [float(t['spool_radius_mm']) for t in sb['tendons']]
    assert cfg.homing.step_mm == 0.5 and cfg.homing.slack_mm == shipped['homing']['slack_mm']
    assert cfg.heater_board == load_hardware_config().heater_board
    with pytest.raises(ValueError, match='must list 3 tendons'):
        HardwareConfig.from_dict({'servo_bus': {'tendons': [{'id': 4}]}})


def test_encoder_geometry():
    tc = dataclasses.replace(load_hardware_config().servo_bus.tendons[0], spool_radius_mm=10.0,
                             gear=2.0, direction=-1, zero=1000)
    # one spool turn (two motor turns) is 2 pi r of tendon, direction -1 counts down
    assert tc.to_mm(1000 - 2 * 4096) == pytest.approx(2 * math.pi * 10.0)
    assert tc.to_counts(tc.to_mm(1234)) == 1234


# --------------------------------------------------------------------------------------------
# Protocol 2.0 on the wire
# --------------------------------------------------------------------------------------------

def test_protocol2_crc_matches_robotis_example_and_the_sdk():
    ping = bytes([0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01])
    assert emu_sb.crc16(ping) == 0x4E19          # the e-Manual's ping example: ... 19 4E
    sdk = PacketHandler(2.0)
    data = bytes(range(256)) * 2
    assert emu_sb.crc16(data) == sdk.updateCRC(0, list(data), len(data))


def test_byte_stuffing_round_trip():
    body = bytes([0x55, 0, 0xFF, 0xFF, 0xFD, 0x01, 0xFF, 0xFF, 0xFD])
    st = emu_sb.add_stuffing(body)
    assert st == bytes([0x55, 0, 0xFF, 0xFF, 0xFD, 0xFD, 0x01, 0xFF, 0xFF, 0xFD, 0xFD])
    assert emu_sb.remove_stuffing(st) == body


@pytest.fixture(scope='module')
def rig(tmp_path_factory):
    raw = load_hardware_config()
    # a loaded machine can stall the test's reads past the 100 ms bus watchdog while a motor
    # moves (the servos then stop, as they should): 1 s here; the watchdog has its own tests
    hw = dataclasses.replace(raw, servo_bus=dataclasses.replace(raw.servo_bus,
                                                                latency_timer_ms=30.0,
                                                                bus_watchdog_ms=1000),
                             heater_board=dataclasses.replace(raw.heater_board,
                                                              read_timeout_ms=100.0,
                                                              watch_period_s=0.5))
    r = EmulatedRig(hw=hw, directory=tmp_path_factory.mktemp('bench'), tau=0.5)
    yield r
    r.close()


def _bus(rig):
    bus = ServoBus(rig.hardware_config().servo_bus, 0.15)
    bus.open()
    return bus


def _read_until_still(bus, goals, timeout=5.0):
    """Read until every servo is within 2 counts of its goal or still for 0.15 s.

    The emulated motors move at a finite speed; a still one is stalled by its tendon.
    """
    end = time.monotonic() + timeout
    last, since = None, time.monotonic()
    while True:
        r = bus.read()
        if r.ok:
            pos = {i: r.servos[i].position for i in goals}
            if all(abs(pos[i] - goals[i]) <= 2 for i in goals):
                return r
            if pos != last:
                last, since = pos, time.monotonic()
            elif time.monotonic() - since > 0.15:
                return r
        if time.monotonic() > end:
            return r
        time.sleep(0.01)


def _read_with_truth(bus, rig, goals, tries=10):
    """A read of the settled servos and the emulator's true pull, taken while nothing moved.

    Within 2 counts of the goal the motor still creeps on; on a loaded machine it can move a
    count or two between the bus read and the look at the emulator. So the truth is taken
    between two reads, and kept only when both reads show the same positions.
    """
    for _ in range(tries):
        r = _read_until_still(bus, goals)
        true = rig.servo.true_pull_mm()
        again = bus.read()
        if r.ok and again.ok and all(r.servos[i].position == again.servos[i].position
                                     for i in goals):
            return r, true
        time.sleep(0.05)
    raise AssertionError(f'the servos did not settle in {tries} tries')


def test_servos_move_at_their_profile_velocity(rig):
    """The emulated motors approach a goal at the Profile Velocity the driver wrote.

    The register check verifies it; the speed comes from the positions read over time,
    against the configured mm/s.
    """
    cfg = dataclasses.replace(rig.hardware_config().servo_bus, profile_velocity_mm_s=20.0)
    bus = ServoBus(cfg, 0.15)
    bus.open()
    try:
        bus.configure()
        assert bus.check_registers() == []
        tc = cfg.tendons[0]
        pv = bus.read_register(tc.id, T.PROFILE_VELOCITY)
        assert pv * T.VELOCITY_UNIT_RPM / 60 * 4096 * tc.mm_per_count == \
            pytest.approx(20.0, rel=0.01)
        bus.enable_torque()
        with rig.world.lock:
            rig.world.temperature[:] = 70.0       # soft joints: nothing stalls the tendon
        zeros = [s.true_zero for s in rig.servo.servos.values()]
        start = rig.servo.true_pull_mm()[0]
        goals = bus.goals_for([start + 12.0, rig.servo.true_pull_mm()[1],
                               rig.servo.true_pull_mm()[2]], zeros)
        t0 = time.monotonic()
        bus.write_goals(goals)
        samples = []
        while time.monotonic() - t0 < 1.2:
            r = bus.read()
            if r.ok:
                samples.append((time.monotonic() - t0,
                                tendon_state(bus.cfg, r, zeros)[0][0] - start))
            time.sleep(0.02)
        mid = [(t, d) for t, d in samples if 1.0 < d < 10.0]
        assert len(mid) >= 5, samples
        slope = np.polyfit([t for t, _ in mid], [d for _, d in mid], 1)[0]
        assert slope == pytest.approx(20.0, rel=0.15)           # mm/s, the profile's
        assert samples[-1][1] == pytest.approx(12.0, abs=0.05)   # and then it arrived
        # a servo whose Profile Velocity was changed behind the driver's back is refused
        bus.torque_off()
        bus._write(tc.id, T.PROFILE_VELOCITY, pv + 40)
        assert any('profile velocity' in b for b in bus.check_registers())
    finally:
        bus.torque_off()
        bus.configure()
        bus.close()


def test_servo_driver_against_the_emulated_bus(rig):
    bus = _bus(rig)
    try:
        assert set(bus.models.values()) == {T.XM430_W350}
        bus.configure()
        assert bus.check_registers() == []
        bus.enable_torque()
        with rig.world.lock:
            rig.world.temperature[:] = 70.0       # soft joints: the tendon moves
        zeros = [s.true_zero for s in rig.servo.servos.values()]
        bus.write_goals(bus.goals_for([20.0, 0.0, 0.0], zeros))
        r, true = _read_with_truth(bus, rig, bus.goals_for([20.0, 0.0, 0.0], zeros))
        assert r.ok
        disp, goal, ten = tendon_state(bus.cfg, r, zeros)
        assert disp == pytest.approx(true, abs=0.02)          # one count is 0.015 mm
        assert goal[0] == pytest.approx(20.0, abs=0.02)
        # tension from the current register: the emulated arm's own tension, to the 2.69 mA unit
        # (and 2 %: the joints cool between the read and this look, the board is off)
        unit = bus.cfg.current_unit_ma * 1e-3 * bus.cfg.tension_per_amp
        assert ten == pytest.approx(rig.world.tension(), abs=unit, rel=0.02)
        assert ten[0] > 0.01
        assert all(s.watchdog == bus.cfg.watchdog_units for s in r.servos.values())
        # EEPROM is locked with torque on: the emulator refuses, the driver says so
        with pytest.raises(ServoError, match='not available to target address'):
            bus._write(1, T.OPERATING_MODE, 3)
    finally:
        bus.torque_off()
        bus.close()


def test_register_check_refuses_torque_on_a_wrong_register(rig):
    bus = _bus(rig)
    try:
        bus.configure()
        bus._write(2, T.OPERATING_MODE, 3)         # position mode: wrong for a tendon
        bad = bus.check_registers()
        assert bad == ['ID 2 operating mode = 3, expected 5']
        with pytest.raises(ServoError, match='torque stays off'):
            bus.enable_torque()
        assert not rig.servo.servos[2].torque
    finally:
        bus.configure()
        bus.close()


def test_servo_faults_seen_by_the_driver(rig):
    bus = _bus(rig)
    try:
        bus.configure()
        bus.enable_torque()
        rig.servo.inject('silent')
        r = bus.read()
        assert not r.ok and r.failure == 'timeout'
        rig.servo.repair()
        rig.servo.inject('corrupt')
        r = bus.read()
        assert not r.ok and r.failure == 'corrupt'
        rig.servo.repair()
        rig.servo.inject('hw_error', 2)
        r = bus.read()
        assert r.ok and r.servos[2].alert and r.servos[2].status_error & T.ALERT_BIT
        assert T.hw_error_names(r.servos[2].hw_error) == ['overload'] and not r.servos[2].torque
        bus.reboot(2)
        time.sleep(0.02)
        r = bus.read()
        assert not r.servos[2].alert and not r.servos[2].torque    # reboot clears, torque off
    finally:
        rig.repair()
        bus.close()


# --------------------------------------------------------------------------------------------
# heater board protocol
# --------------------------------------------------------------------------------------------

def test_heater_crc_check_value_and_framing():
    assert hp.crc16_ccitt(b'123456789') == 0x29B1      # CRC-16/CCITT-FALSE's check value
    f = hp.encode_frame(hp.MsgType.SET, hp.encode_set(True, [25.0, 70.5]), seq=7)
    assert f[:2] == b'\xa5\x5a' and f[2] == hp.PROTOCOL_VERSION and f[3] == 7 and f[5] == 6
    # docs/heater_protocol.md's example, byte for byte
    assert f == bytes.fromhex('a55a010702060102c4098a1bbaa0')
    p = hp.FrameParser()
    frames = p.feed(b'\x00\xa5garbage' + f[:5]) + p.feed(f[5:] + f)
    assert [fr.seq for fr in frames] == [7, 7] and all(fr.crc_ok for fr in frames)
    assert hp.decode_set(frames[0].payload) == (True, [25.0, 70.5])
    bad = bytearray(f)
    bad[7] ^= 1
    assert p.feed(bytes(bad))[0].crc_ok is False
    st = hp.BoardState(1, 5, (hp.ChannelState(30.0, 60.0, 0.5, 4),))
    back = hp.decode_state(hp.encode_state(st, [hp.T_OPEN]))
    assert back.flag('enabled') and back.channels[0].temperature_c == -math.inf


def test_heater_loop_follows_the_thermal_lag_and_its_watchdog(rig):
    hb = rig.hardware_config().heater_board
    board = HeaterBoard(hb, 15)
    try:
        info = board.open()
        assert info.protocol == 1 and info.channels == 15 and info.watchdog_ms == hb.watchdog_ms
        with rig.world.lock:
            rig.world.temperature[:] = 25.0
        board.set(True, [30.0] * 15)                # 5 degC: the loop stays unsaturated
        t0 = time.monotonic()
        while time.monotonic() - t0 < rig.heater.tau:
            st = board.set(True, [30.0] * 15)
            time.sleep(0.01)
        st = board.get_state()
        err = 30.0 - np.asarray(st.temperatures)
        # first-order lag: after one time constant e^-1 of the step is left (timing slack)
        assert np.all(err > 5.0 * math.exp(-1.6)) and np.all(err < 5.0 * math.exp(-0.6))
        assert st.flag('enabled') and all(0 < d < 1 for d in st.duties)
        time.sleep(hb.watchdog_ms / 1e3 + 0.1)       # the host goes silent
        st = board.get_state()
        assert st.flag('watchdog_lapsed') and not st.flag('enabled')
        assert all(d == 0 for d in st.duties)
        with pytest.raises(HeaterCommError, match='fault latched'):
            board.set(True, [30.0] * 15)
        assert board.clear_faults().flags == 0
        rig.heater.inject('silent')
        with pytest.raises(HeaterCommError) as e:
            board.get_state()
        assert e.value.kind == 'timeout'
    finally:
        rig.repair()
        board.off()
        board.close()


def _state(T, sp, enabled=True, flags=0):
    return hp.BoardState(1 if enabled else 0, 0,
                         tuple(hp.ChannelState(t, s, 0.5, flags) for t, s in zip(T, sp)))


def test_heater_monitor_checks():
    cfg = dataclasses.replace(load_hardware_config().heater_board, watch_period_s=10.0,
                              runaway_window_s=1.0)
    m = HeaterMonitor(cfg, 1)
    # heating 30 -> 70 degC, rising 2 degC every 5 s: fine; then stuck at 40 for 10 s: no rise
    t, T = 0.0, 30.0
    for _ in range(4):
        assert m.update(_state([T], [70.0]), t) == []
        t, T = t + 5.0, T + 2.0
    found = []
    for _ in range(12):
        t += 1.0
        found += m.update(_state([T], [70.0]), t)
    assert [f.name for f in found][:1] == ['heater_no_rise']
    # a lowered setpoint cools from above: not a runaway; above it and rising: runaway
    m.reset()
    out = [m.update(_state([90.0 - 2 * k], [25.0]), k * 0.25) for k in range(8)]
    assert all(o == [] for o in out)
    m.reset()
    out = sum((m.update(_state([80.0 + k], [60.0]), k * 0.25) for k in range(8)), [])
    assert out and out[0].name == 'heater_runaway'
    assert m.update(_state([cfg.hard_max_c + 1], [90.0]), 100.0)[0].name == 'heater_runaway'
    assert m.update(_state([-40.0], [25.0]), 101.0)[0].name == 'thermistor_open'
    assert m.update(_state([math.inf], [25.0]), 102.0)[0].name == 'thermistor_short'


def test_fault_table_covers_the_spec_rows():
    spec_rows = {'servo status packets stop or arrive corrupt',
                 'servo hardware-error bit (overload, overheating, voltage)',
                 'servo rebooted (torque off, position lost)', 'serial bus unplugged',
                 'heater does not warm (wire broken)', 'heater runs away',
                 'thermistor open or shorted', 'heater board silent',
                 'tracker drops out or goes stale'}
    assert {f.row for f in FAULTS} == spec_rows
    lines = fault_help().splitlines()
    assert lines[0::2] == [f.name for f in FAULTS]
    assert all(line.startswith('    ') for line in lines[1::2])
