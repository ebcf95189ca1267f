"""A plan run offline on a simulated arm, as a recording.

The :class:`~origami_ros.calibration.data.Recording` ``sim_node`` + the recorder would give,
without ROS (tests, the plan's identifiability proof).

The arm is :class:`origami_ros.sim.simulator.Simulator` with the arm file (the same physics and the
same sensor model as ``sim_node``): heating is stepped at ``temp_hz`` (one temperature read per
step), every command is held ``dwell_s`` and read ``round(window_s * sample_hz)`` times at the
middle of its window (the last ``window_s`` of the dwell; the equilibrium is taken as constant
over the window, which the settled temperatures make true to well below the noise).
"""
from __future__ import annotations

import numpy as np

from origami_ros.sim.simulator import Simulator

from .arm_file import ArmFile
from .data import CHANNELS, Recording, Scatter
from .plan import Plan

__all__ = ['simulate_recording']


def simulate_recording(plan: Plan, arm: ArmFile, seed: int = 0, temp_hz: float = 2.0,
                       name: str = 'synthetic', tensions: bool = True) -> Recording:
    """Run ``plan`` on ``arm`` (its physics and its sensors' noise, seeded).

    Args:
        plan: the excitation plan.
        arm: the (true) arm file.
        seed: seed of the sensor noise.
        temp_hz: temperature reads per second while heating.
        name: the recording's name.
        tensions: record tensions (False: a recording without them, for the error paths).
    """
    if plan.n_modules != arm.n_modules:
        raise ValueError(f'plan {plan.name!r} is for {plan.n_modules} modules, arm '
                         f'{arm.name!r} has {arm.n_modules}')
    th = arm.thermal_params()
    sim = Simulator(arm.n_modules, th, arm=arm, seed=seed)
    n3 = 3 * arm.n_modules
    t = 0.0
    sp_t, sp = [0.0], [np.full(n3, th.ambient)]
    temp_t, temp = [], []
    win = {k: [] for k in ('t', 'episode', 'heldout', 'command', 'tip', 'tension',
                           'displacement', 'n')}
    scatter = {c: Scatter() for c in CHANNELS}
    n_read = max(1, int(round(plan.window_s * plan.sample_hz)))
    for e, ep in enumerate(plan.episodes):
        sim.set_setpoints(np.asarray(ep.setpoints, float))
        sp_t.append(t)
        sp.append(sim.thermal.setpoint.copy())
        sim.command(np.zeros(3))
        steps = max(1, int(np.ceil(ep.heat_s * temp_hz)))
        for _ in range(steps):
            sim.step(ep.heat_s / steps)
            t += ep.heat_s / steps
            temp_t.append(t)
            temp.append(sim.sense()['temperature_c'])
        for D in ep.commands:
            sim.command(np.asarray(D, float))
            first = plan.dwell_s - 0.5 * plan.window_s
            sim.step(first)
            t += first
            reads = [sim.sense() for _ in range(n_read)]
            tip = np.array([r['tip_mm'] for r in reads])
            ten = np.array([r['tension'] for r in reads])
            dis = np.array([r['displacement_mm'] for r in reads])
            tmp = np.array([r['temperature_c'] for r in reads])
            scatter['tip'].add(tip)
            scatter['tension_rel'].add(ten, rel_to=ten.mean(axis=0))
            scatter['temperature'].add(tmp)
            scatter['displacement'].add(dis)
            temp_t.append(t)
            temp.append(tmp[0])
            win['t'].append(t)
            win['episode'].append(e)
            win['heldout'].append(ep.heldout)
            win['command'].append(sim.applied_command_mm)
            win['tip'].append(tip.mean(axis=0))
            win['tension'].append(ten.mean(axis=0))
            win['displacement'].append(dis.mean(axis=0))
            win['n'].append(n_read)
            rest = 0.5 * plan.window_s
            sim.step(rest)
            t += rest
    rec = Recording(name=name, n_modules=arm.n_modules, ambient=th.ambient,
                    setpoint_t=np.array(sp_t), setpoint=np.array(sp),
                    temp_t=np.array(temp_t), temp=np.array(temp),
                    t=np.array(win['t']), episode=np.array(win['episode']),
                    heldout=np.array(win['heldout']), command=np.array(win['command']),
                    tip=np.array(win['tip']), tension=np.array(win['tension']),
                    displacement=np.array(win['displacement']), n=np.array(win['n']),
                    scatter=scatter, has_tension=tensions,
                    meta={'plan': plan.name, 'arm': arm.name, 'source': 'synthetic'})
    if not tensions:
        rec.tension[:] = 0.0
    return rec
