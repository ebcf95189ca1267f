"""``origami-jog``: move one tendon at a time by small steps, for bring-up (no ROS needed).

    origami-jog --port /dev/ttyUSB0 --heater-port /dev/ttyACM0 --arm-config my_arm.yaml
    origami-jog --emulated                       # the same on the device emulators
    origami-jog --emulated --script "1+ 1+ 2+ t70 1- q"

It opens the devices with the hardware backend's own code (:class:`origami_ros.hardware.arm.
HardwareArm`: register checks before torque, homing unless ``--no-home``), then reads commands,
one per line (or from ``--script``, separated by spaces):

* ``1+`` / ``1-`` (``2±``, ``3±``): tendon k by ``+/- step`` mm (``--step``, default
  ``jog.step_mm`` of the hardware config, at most ``jog.max_step_mm``); the others stay;
* ``t<C>``: every heater setpoint to C degC (``t0``: heaters off); ``h``: home again;
* ``r``: release every tendon to 0 in steps; ``q``: quit (heaters off, tendons held).

After each command it prints the tendon displacements, commands and tensions, the temperatures,
the tip (the tracker's is not available here: the model's estimate at the measured state) and any
fault, which stops all motion until the tool is restarted.
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from origami_ros.calibration.arm_file import load_arm
from origami_ros.hardware.arm import HardwareArm, StartError
from origami_ros.hardware.config import load_hardware_config


def _settle(arm: HardwareArm, seconds: float) -> object:
    t0 = time.monotonic()
    s = None
    while time.monotonic() - t0 < seconds:
        s = arm.step() or s
        time.sleep(0.02)
    return s


def _show(arm: HardwareArm, s: object, out: object) -> None:
    if s is None:
        print('no state yet', file=out)
        return
    T = s.temperature_c
    print(f'tendons  {np.round(s.displacement_mm, 2).tolist()} mm (command '
          f'{np.round(s.command_mm, 2).tolist()} mm), tension {np.round(s.tension, 4).tolist()}'
          f'\nheaters  {float(T.min()):.1f}..{float(T.max()):.1f} degC (setpoints '
          f'{float(s.setpoint_c.min()):.1f}..{float(s.setpoint_c.max()):.1f})\ntip      '
          f'{np.round(s.tip_mm, 2).tolist()} mm ({s.tip_source})\nstatus   '
          f'{arm.supervisor.summary() if arm.supervisor.faulted else "ok"}', file=out, flush=True)


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``origami-jog`` (module docstring)."""
    ap = argparse.ArgumentParser(prog='origami-jog', description=__doc__.split('\n')[0])
    ap.add_argument('--port', help='the Dynamixel bus (e.g. /dev/ttyUSB0)')
    ap.add_argument('--heater-port', help='the heater board (e.g. /dev/ttyACM0)')
    ap.add_argument('--arm-config', help='the arm file (required with real ports)')
    ap.add_argument('--hardware-config', default=None, help='default config/hardware.yaml')
    ap.add_argument('--emulated', action='store_true', help='on the device emulators')
    ap.add_argument('--no-home', action='store_true', help='trust the configured zeros')
    ap.add_argument('--step', type=float, default=None, help='jog step, mm')
    ap.add_argument('--script', default=None, help='commands separated by spaces (no stdin)')
    return ap


def _devices(args: argparse.Namespace) -> tuple:
    """``(hardware config, emulated rig or None)``, or ``(None, None)`` refused (printed)."""
    try:
        if args.emulated:      # the emulators are a process on a shared machine: its settings
            from origami_ros.cli.backends import emulated_hardware_dict  # noqa: PLC0415
            from origami_ros.hardware.config import HardwareConfig  # noqa: PLC0415

            hw = HardwareConfig.from_dict(emulated_hardware_dict(args.hardware_config))
        else:
            hw = load_hardware_config(args.hardware_config)
    except ValueError as e:
        print(f'origami-jog: {e}', file=sys.stderr)
        return None, None
    rig = None
    if args.emulated:
        from origami_ros.hardware.emulators.rig import EmulatedRig  # noqa: PLC0415

        rig = EmulatedRig(load_arm(args.arm_config), hw, tau=0.5)
        hw = rig.hardware_config()
    else:
        missing = [f for f, v in (('--port', args.port), ('--heater-port', args.heater_port),
                                  ('--arm-config', args.arm_config)) if not v]
        if missing:
            print(f'origami-jog: give {", ".join(missing)} (or --emulated); nothing is opened '
                  f'by default', file=sys.stderr)
            return None, None
        hw = hw.with_ports(args.port, args.heater_port)
    return hw, rig


def _commands(script: str | None):
    """The commands: the script's words (each echoed), else stdin's lines, until the end."""
    cmds = script.split() if script is not None else None
    while True:
        if cmds is not None:
            if not cmds:
                return
            c = cmds.pop(0)
            print(f'> {c}', flush=True)
        else:
            line = sys.stdin.readline()
            if not line:
                return
            c = line.strip()
        yield c


def _apply(arm: HardwareArm, c: str, target: np.ndarray, step: float) -> np.ndarray | None:
    """Carry out command ``c``; the new target (mm), None when nothing was done."""
    if len(c) == 2 and c[0] in '123' and c[1] in '+-':
        k = int(c[0]) - 1
        target[k] = max(0.0, target[k] + (step if c[1] == '+' else -step))
        why = arm.command(target)
        if why:
            print(why, flush=True)
    elif c.startswith('t'):
        try:
            v = float(c[1:])
        except ValueError:
            print(f'bad temperature {c[1:]!r}', flush=True)
            return None
        if v <= 0:
            arm.heaters_to_ambient()
        else:
            arm.set_setpoints(np.full(3 * arm.n, min(v, 90.0)))
    elif c == 'h':
        st = arm.state
        arm._write_mm(arm.homing.start(st.displacement_mm))
        while not arm.homed and not arm.homing.failed:
            arm.step()
            time.sleep(0.02)
        target = np.zeros(3)
    elif c == 'r':
        while np.any(target > 0):
            target = np.maximum(target - step, 0.0)
            arm.command(target)
            _settle(arm, 0.05)
    elif c:
        print('commands: 1+ 1- 2+ 2- 3+ 3- t<degC> h r q', flush=True)
        return None
    return target


def main(argv: list[str] | None = None) -> int:
    """Run the tool; returns the exit status (2: refused at start)."""
    args = build_parser().parse_args(argv)
    hw, rig = _devices(args)
    if hw is None:
        return 2
    step = min(args.step or hw.jog.step_mm, hw.jog.max_step_mm)
    try:
        arm = HardwareArm(hw, load_arm(args.arm_config), home=not args.no_home)
        print(arm.start(), flush=True)
    except (StartError, ValueError) as e:
        print(f'origami-jog: {e}', file=sys.stderr)
        if rig is not None:
            rig.close()
        return 2
    try:
        t0 = time.monotonic()
        while not arm.homed and not arm.homing.failed and time.monotonic() - t0 < 60:
            arm.step()
            time.sleep(0.02)
        if not arm.homed:
            print(f'homing failed: {arm.homing.error or "timeout"}', file=sys.stderr)
            return 1
        print(f'homed; zeros {arm.zeros} counts; step {step:g} mm', flush=True)
        target = np.zeros(3)
        s = _settle(arm, 0.2)
        _show(arm, s, sys.stdout)
        for c in _commands(args.script):
            if c == 'q':
                break
            done = _apply(arm, c, target, step)
            if done is None:
                continue
            target = done
            s = _settle(arm, 0.3)
            _show(arm, s, sys.stdout)
        return 0
    finally:
        arm.close()
        if rig is not None:
            rig.close()


if __name__ == '__main__':
    raise SystemExit(main())
