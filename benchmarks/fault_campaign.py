#!/usr/bin/env python3
r"""Fault campaign: every fault of the spec's table, N injections each at random times.

    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=131 \\
      .venv/bin/python benchmarks/fault_campaign.py --trials 10 \\
      --out docs/fault_campaign.json

One stack, as ``origami-bringup --backend emulated`` builds it (``device_emulators`` in its own
process; ``hardware_node``, ``stiffness_scheduler``, ``policy_node`` (the shipped checkpoint) and
``episode_recorder`` in this one). For each trial: the policy starts an episode (``~/restart``),
at a random time ``--at-min``..``--at-max`` s into it the fault is injected, and the trial records
whether it was detected (and how long after the injection), whether the safe state was reached
(and how long after the detection; communication faults must be within 100 ms), whether the
episode ended with the fault's reason, whether the recording names it (``/diagnostics`` ERROR
and ``/arm_fault``), and whether every process is still alive. Then the emulators are repaired,
the fault cleared (``~/clear_fault``) and the next trial starts from the measured state.
Writes the JSON and prints a Markdown table (docs/hardware.md has the last one).
"""
from __future__ import annotations

import argparse
import json
import random
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from origami_ros.cli import backends
from origami_ros.cli.bringup import bringup_settings, node_parameters, resolve_checkpoint
from origami_ros.hardware.faults import BY_NAME, FAULT_NAMES
from origami_ros.model.warmup import warm
from origami_ros.node_support.parameter_schema import load_schema
from origami_ros.nodes import node_class
from origami_ros.nodes.common import param_overrides


def log(s: str) -> None:
    """A progress line on stderr."""
    print(f'[campaign] {s}', file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--trials', type=int, default=10)
    ap.add_argument('--faults', default=','.join(FAULT_NAMES))
    ap.add_argument('--at-min', type=float, default=0.5)
    ap.add_argument('--at-max', type=float, default=4.0)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--episode-steps', type=int, default=70,
                    help='policy steps of an episode (10 Hz); it must outlast --at-max plus '
                         'the slowest detection')
    ap.add_argument('--drain-s', type=float, default=1.0,
                    help='spin this long after the safe state before the recording is closed '
                         '(the recorder is a subscriber: its callbacks may lag on a busy machine)')
    ap.add_argument('--out', default='docs/fault_campaign.json')
    ap.add_argument('--append', action='store_true',
                    help='add the trials to those already in --out (and summarise them all)')
    ap.add_argument('--work', default='out/fault_campaign')
    ap.add_argument('--summarise', default=None,
                    help='only rebuild the summary and table of a saved campaign JSON')
    args = ap.parse_args(argv)
    if args.summarise:
        data = json.loads(Path(args.summarise).read_text())
        data['summary'] = summarise(data['trials'])
        Path(args.summarise).write_text(json.dumps(data, indent=1))
        print(markdown(data['summary']))
        return 0
    faults = [f for f in args.faults.split(',') if f]
    for f in faults:
        if f not in BY_NAME:
            print(f'unknown fault {f}', file=sys.stderr)
            return 2
    rng = random.Random(args.seed)
    bs = bringup_settings()
    ckpt, design, err = resolve_checkpoint(None, str(bs.get('task', 'one_obstacle')), 'coopt')
    if err:
        print(err, file=sys.stderr)
        return 2
    n = int(design['n_modules'])
    work = Path(args.work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    params = node_parameters()
    params['sim_node'].update(n_modules=n, task=design['task'])
    params['stiffness_scheduler'].update(n_modules=n, design_file=ckpt)
    params['stiffness_scheduler'].pop('target_stiffness', None)
    # the episode runs its full length (--episode-steps at 10 Hz) instead of ending on arrival
    # (~4 s): every injection (--at-min..--at-max) and its detection (<= 2 s) then fall inside a
    # running episode, which the fault, not the arrival, must end
    params['policy_node'].update(n_modules=n, checkpoint=ckpt, arrival_hold_steps=0,
                                 max_steps=args.episode_steps)
    params['episode_recorder'].update(
        output_dir=str(work), auto_start=False, n_modules=n, task=design['task'], scene=False,
        topics=backends.recorder_topics(load_schema('episode_recorder').defs['topics'].default))
    setup = backends.prepare('emulated', params, str(work), '', bs, log=log)
    if setup.error:
        print(setup.error, file=sys.stderr)
        return 2
    warm(n, log=log)
    rclpy.init(args=['fault_campaign'], signal_handler_options=SignalHandlerOptions.NO)
    nodes = []
    results = []
    try:
        names = ['stiffness_scheduler', 'policy_node', 'episode_recorder', 'hardware_node']
        for nm in names:
            nodes.append(node_class(nm)(parameter_overrides=param_overrides(params[nm])))
        by = dict(zip(names, nodes))
        hw, pol, rec = by['hardware_node'], by['policy_node'], by['episode_recorder']
        client = rclpy.create_node('campaign')
        nodes.append(client)
        repair = client.create_client(Trigger, 'emulator/repair')
        ex = SingleThreadedExecutor()
        for nd in nodes:
            ex.add_node(nd)

        def spin_until(pred: Callable[[], bool], timeout: float) -> bool:
            end = time.monotonic() + timeout
            while not pred():
                if time.monotonic() > end:
                    return False
                ex.spin_once(timeout_sec=0.02)
            return True

        assert spin_until(lambda: pol.ready, 300), 'no /stiffness_ready'
        for fault in faults:
            for trial in range(args.trials):
                fr = backends.FaultRun(fault, rng.uniform(args.at_min, args.at_max), client, hw,
                                       log)
                # the episode needs the tracker only for the fault that says so
                hw.set_parameters([Parameter('tracker_required',
                                             value=fault == 'tracker_dropout_required')])
                path = rec.start_episode()
                pol._on_restart(Trigger.Request(), Trigger.Response())
                ok = spin_until(lambda: pol.ctl.phase == 'running', 60)
                fr.start()
                spin_until(lambda fr=fr: (fr.tick(), fr.sent and fr.settled)[1], 30)
                settled = fr.settled
                if fr.spec.safe_state:
                    spin_until(lambda: pol.ctl.done, 5)
                spin_until(lambda fr=fr: fr.injected is not None, 5)
                spin_until(lambda: False, args.drain_s)   # the safe state's messages recorded
                res = fr.result()
                reason = pol.ctl.done_reason
                rec.stop_episode('campaign')
                rf = backends.recorded_faults(path)
                res.update(trial=trial, started=ok, settled=settled, recording=str(path),
                           episode_reason=reason,
                           # over (its reason may be the heaters' stiffness loss of the same
                           # instant; the fault is named on /goal_status and /arm_fault)
                           episode_ended=bool(reason) if fr.spec.safe_state else None,
                           recorded_error=fault in rf['diagnostics_errors'],
                           recorded_arm_fault=any(a.startswith(fault) for a in rf['arm_fault']),
                           model_took_over=rf['tip_sources'].get('model', 0) > 0,
                           emulator_alive=setup.emulator_alive)
                fut = repair.call_async(Trigger.Request())
                spin_until(fut.done, 10)
                spin_until(lambda: False, 0.3)
                # as a person would: clear, and again while the devices are not back yet
                # (e.g. the tracker's first poses after its repair)
                for _ in range(20):
                    if not hw.arm.supervisor.faulted:
                        break
                    r = hw._on_clear(Trigger.Request(), Trigger.Response())
                    res['cleared'] = r.success
                    res['clear_message'] = r.message
                    if not r.success:
                        spin_until(lambda: False, 0.5)
                spin_until(lambda: hw.arm.homed and not hw.arm.supervisor.faulted and
                           hw.arm.state is not None and hw.arm.state.valid, 60)
                results.append(res)
                log(f'{fault} #{trial}: detected {res.get("fault_detected_s")} s, safe '
                    f'{res.get("safe_state_s")} s, {reason[:60]}')
                Path(args.out + '.partial').write_text(json.dumps({'trials': results}, indent=1))
    finally:
        for nd in reversed(nodes):
            try:
                nd.destroy_node()
            except Exception as e:
                log(f'destroy: {e}')
        rclpy.try_shutdown()
        setup.close()
    commands = [' '.join(sys.argv)]
    if args.append and Path(args.out).is_file():
        old = json.loads(Path(args.out).read_text())
        keep = [r for r in old.get('trials', []) if r['fault'] not in faults]
        results = keep + results
        commands = old.get('commands', [old.get('command', '')]) + commands
    table = summarise(results)
    Path(args.out).write_text(json.dumps({'commands': commands, 'trials': results,
                                          'summary': table}, indent=1))
    print(markdown(table))
    return 0


def ended_by_fault(reason: str | None) -> bool:
    """Whether the running episode was ended by the fault, not by arrival or its length.

    The reason names the fault, or the loss of stiffness_ready that the heaters' switch-off
    causes in the same instant.
    """
    return bool(reason) and reason not in ('arrived', 'max_steps')


def summarise(results: list[dict]) -> dict:
    """Per fault: trials, how many passed (detected, named, safe state) and the latencies."""
    out = {}
    for f in dict.fromkeys(r['fault'] for r in results):
        rs = [r for r in results if r['fault'] == f]
        spec = BY_NAME[f]
        det = [r['fault_detected_s'] for r in rs if r.get('fault_detected_s') is not None]
        safe = [r['safe_state_s'] for r in rs if r.get('safe_state_s') is not None]
        if spec.safe_state:
            # the injected fault itself, detected after its injection (not another, nor one
            # still latched from before), ended the running episode
            good = [r for r in rs if r.get('safe_state_s') is not None and
                    r.get('detected_as') == f and (r.get('fault_detected_s') or -1) >= 0 and
                    ended_by_fault(r['episode_reason']) and
                    r['recorded_error'] and r['recorded_arm_fault'] and r['emulator_alive'] and
                    (not spec.comm or r['safe_state_s'] <= 0.1)]
        else:
            good = [r for r in rs if (r.get('fault_detected_s') or -1) >= 0 and
                    r['model_took_over'] and r['emulator_alive']]
        out[f] = {'row': spec.row, 'trials': len(rs), 'ok': len(good), 'comm': spec.comm,
                  'detected_median_s': round(float(np.median(det)), 3) if det else None,
                  'detected_max_s': round(max(det), 3) if det else None,
                  'safe_median_s': round(float(np.median(safe)), 3) if safe else None,
                  'safe_max_s': round(max(safe), 3) if safe else None}
    return out


def markdown(table: dict) -> str:
    """The :func:`summarise` table as a Markdown table."""
    lines = [('| fault | spec row | ok / trials | detected after injection, median / max (s) | '
              'safe state after detection, median / max (s) |'), '|---|---|---|---|---|']
    for f, t in table.items():
        safe = 'WARN only (model estimate)' if t['safe_median_s'] is None and \
            not BY_NAME[f].safe_state else f'{t["safe_median_s"]} / {t["safe_max_s"]}'
        lines.append(f'| `{f}` | {t["row"]} | {t["ok"]} / {t["trials"]} | '
                     f'{t["detected_median_s"]} / {t["detected_max_s"]} | {safe} |')
    return '\n'.join(lines)


if __name__ == '__main__':
    raise SystemExit(main())
