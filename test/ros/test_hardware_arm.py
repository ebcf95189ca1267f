"""The hardware backend's logic (no ROS) on the emulated bench: homing, estimate, every fault.

Each fault of the spec's table is injected into the emulators while the arm is loaded and
heated; the expectations come from the emulators' own state (the board's supply and duty, the
servos' torque and goal registers, the true zero), not from the backend's report of itself.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from origami_ros.calibration.arm_file import load_arm
from origami_ros.hardware import dxl_table as T
from origami_ros.hardware.arm import HardwareArm, StartError
from origami_ros.hardware.config import load_hardware_config
from origami_ros.hardware.emulators.rig import EmulatedRig
from origami_ros.hardware.faults import FAULTS

SETPOINT = 78.0


def _hw():
    raw = load_hardware_config()
    return dataclasses.replace(
        raw, servo_bus=dataclasses.replace(raw.servo_bus, latency_timer_ms=30.0,
                                           bus_watchdog_ms=1000),
        heater_board=dataclasses.replace(raw.heater_board, read_timeout_ms=60.0,
                                         comm_fail_s=0.2, watchdog_ms=280, watch_period_s=0.6),
        tracker=dataclasses.replace(raw.tracker, max_age_s=0.3))


def _run(arm, rig, seconds, until=None):
    """Step the arm at ~50 Hz feeding it the tracker, for ``seconds`` or until ``until()``."""
    t0 = time.monotonic()
    s = None
    while time.monotonic() - t0 < seconds:
        pose = rig.tracker_pose()
        if pose is not None:
            arm.tracker_pose('tracker', pose[0], pose[1], time.monotonic())
        s = arm.step() or s
        if until is not None and until():
            break
        time.sleep(0.02)
    return s


@pytest.fixture(scope='module')
def bench(tmp_path_factory):
    rig = EmulatedRig(hw=_hw(), directory=tmp_path_factory.mktemp('bench'), tau=0.1)
    arm = HardwareArm(rig.hardware_config(), load_arm())
    arm.start()
    yield rig, arm
    arm.close()
    rig.close()


def test_refuses_without_ports():
    with pytest.raises(StartError, match='no port for the servo bus'):
        HardwareArm(load_hardware_config(), load_arm())


def test_homing_finds_the_true_zero_and_the_estimate_matches_the_arm(bench):
    rig, arm = bench
    _run(arm, rig, 30.0, until=lambda: arm.homed)
    assert arm.homed, arm.homing.phase
    step = arm.hw.homing.step_mm
    for k, (tc, s) in enumerate(zip(arm.hw.servo_bus.tendons, rig.servo.servos.values())):
        found = tc.to_mm(arm.zeros[k], 0)                 # the homed zero, in mm of counts
        true = tc.to_mm(s.true_zero, 0)
        assert true - step - 0.02 <= found <= true + 0.02  # the last slack step before taut
    arm.set_setpoints(np.full(15, SETPOINT))
    _run(arm, rig, 10.0, until=lambda: np.all(np.abs(rig.world.temperature - SETPOINT) < 0.5))
    assert arm.command([25.0, 5.0, 0.0]) == ''
    # the motors move at their speed (~48 mm/s): until they are there, then the tracker's rate
    _run(arm, rig, 5.0, until=lambda: not rig.servo.moving)
    s = _run(arm, rig, 0.3)
    assert s.command_mm == pytest.approx([25.0, 5.0, 0.0], abs=0.05)
    assert s.tip_source == 'tracker'
    true_tip = rig.world.tip()[0]
    assert np.linalg.norm(s.tip_mm - true_tip) < 0.5
    # the model at the measured displacements and temperatures: the same arm, homed to < 0.25 mm
    assert np.linalg.norm(np.asarray(s.eq.tip_position) - true_tip) < 1.5
    assert s.temperature_c == pytest.approx(np.full(15, SETPOINT), abs=1.0)


@pytest.mark.parametrize('spec', FAULTS, ids=[f.name for f in FAULTS])
def test_fault_reaches_the_safe_state_and_clears(bench, spec):
    rig, arm = bench
    if not arm.homed:
        pytest.skip('homing failed (see the homing test)')
    arm.hw = dataclasses.replace(arm.hw, tracker=dataclasses.replace(
        arm.hw.tracker, required=spec.name == 'tracker_dropout_required'))
    arm.set_setpoints(np.full(15, SETPOINT))
    _run(arm, rig, 1.0)
    assert arm.command([20.0, 0.0, 5.0]) == ''
    _run(arm, rig, 0.3)
    assert not arm.supervisor.faulted, arm.supervisor.summary()
    rig.inject(spec.name)
    if not spec.safe_state:                          # WARN: the model's estimate takes over
        s = _run(arm, rig, 3.0, until=lambda: arm.tracker_stale_wall is not None)
        s = _run(arm, rig, 0.1)
        assert s.tip_source == 'model' and not arm.supervisor.faulted
        assert arm.command([20.0, 0.0, 5.0]) == ''   # the arm still obeys
        rig.repair()
        s = _run(arm, rig, 0.3)
        assert s.tip_source == 'tracker'
        return
    _run(arm, rig, 6.0, until=lambda: arm.supervisor.safe)
    sup = arm.supervisor
    assert sup.faulted and sup.active.name == spec.name, sup.summary()
    assert sup.safe, sup.summary()
    if spec.comm:
        assert sup.safe_t - sup.active.t <= 0.1, sup.summary()
    # the devices' own state: every heater off (supply open, duty 0, or its watchdog lapsed)
    _run(arm, rig, 0.4)                              # the board's watchdog is 280 ms
    h = rig.heater
    assert (not h.enabled or h.fault_latched) and np.all(h.duty[[k for k in range(15)
                                                                 if not h._has('runaway', k)]]
                                                         == 0)
    if spec.name == 'heater_runaway':
        assert not h.enabled                         # the supply is open: the stuck switch too
    # tendons: torque on with goal = present, or reported lost
    for s in rig.servo.servos.values():
        if s.torque and spec.device != 'servo_port':
            assert abs(s.get(T.GOAL_POSITION) - s.get(T.PRESENT_POSITION)) <= 1
    assert arm.command([25.0, 0.0, 0.0]).startswith('refused')       # nothing moves
    statuses = {st.name: st for st in arm.statuses()}
    assert statuses['arm: safety'].level == 2 and statuses['arm: safety'].values['fault'] == \
        spec.name
    if spec.name == 'tracker_dropout_required':
        # cleared while the tracker is still stale, it would latch again at once: refused
        assert arm.clear_fault().startswith('tracker still stale')
        assert arm.supervisor.faulted
    # a person repairs it and clears: the arm resumes where it is measured, nothing jumps
    rig.repair()
    _run(arm, rig, 0.3)
    assert arm.clear_fault() == '', arm.supervisor.summary()
    rehome = spec.name in ('servo_hw_error', 'servo_reboot')    # torque was lost: homed again
    for i, s in rig.servo.servos.items():        # held where it was measured, torque on
        assert s.torque and (rehome or s.get(T.GOAL_POSITION) == arm.bus.written[i])
        # the joints cool with the heaters off and stiffen: a tendon may yield (the current
        # limit) but never pulls beyond what it holds
        assert s.get(T.PRESENT_POSITION) <= s.get(T.GOAL_POSITION) + 1
    s = _run(arm, rig, 30.0, until=lambda: arm.homed and arm.state is not None and
             arm.state.valid)
    assert arm.homed and not arm.supervisor.faulted
    # the joints cooled while the heaters were off: the tendons may have yielded since (the
    # current limit), never pulled beyond what they held
    assert np.all(s.displacement_mm <= s.command_mm + 0.05)


def test_a_late_status_packet_is_a_write_behind_not_a_reboot(bench):
    """A reply that came a read late shows an earlier write's goal: no fault.

    Any other goal with torque on is a servo that lost its registers (servo_reboot).
    """
    rig, arm = bench
    if not arm.homed:
        pytest.skip('homing failed (see the homing test)')
    if arm.supervisor.faulted:
        rig.repair()
        _run(arm, rig, 0.3)
        assert arm.clear_fault() == '', arm.supervisor.summary()
    r = arm.bus.read()
    assert r.ok and all(s.torque for s in r.servos.values())
    old = {i: s.goal for i, s in r.servos.items()}
    assert all(arm.bus.written[i] == g for i, g in old.items())
    # two writes after that read: the emulated servos' own goal registers follow them
    for step in (8, 16):
        assert arm.bus.write_goals({i: g + step for i, g in old.items()}) == ''
    now = arm.bus.read()          # answered after both writes (the bus keeps their order)
    assert now.ok and all(now.servos[i].goal == g + 16 for i, g in old.items())
    assert all(rig.servo.servos[i].get(T.GOAL_POSITION) == g + 16 for i, g in old.items())
    late_before = arm.late_replies
    # the first read's packets arriving as the answer to a later read: a write (two) behind
    arm._check_servos(r, time.monotonic())
    assert not arm.supervisor.faulted, arm.supervisor.summary()
    assert arm.late_replies == late_before + len(old)
    # a goal never written, torque on: its registers were reset
    first = next(iter(old))
    lost = dataclasses.replace(r, servos={**r.servos, first: dataclasses.replace(
        r.servos[first], goal=old[first] + 12345)})
    arm._check_servos(lost, time.monotonic())
    assert arm.supervisor.faulted and arm.supervisor.active.name == 'servo_reboot'
    assert 'was written' in arm.supervisor.active.detail
    rig.repair()
    _run(arm, rig, 6.0, until=lambda: arm.supervisor.safe)
    _run(arm, rig, 0.3)
    assert arm.clear_fault() == '', arm.supervisor.summary()
