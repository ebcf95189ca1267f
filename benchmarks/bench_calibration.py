"""Fit time and accuracy for one recording of the default excitation plan.

Issue 21's target: under 5 minutes on this machine.

    .venv/bin/python benchmarks/bench_calibration.py --seeds 0 1 --out docs/calibration/bench.json

Per seed: a true arm drawn well outside nominal (origami_ros.calibration.arms.WELL_OUTSIDE),
the default plan run on it offline with noise 0.5 mm / 0.5 degC / 2 %, fitted from the nominal
file. Wall and CPU seconds of the fit, its evaluations, held-out RMSE beside the noise floor, the
largest relative error of the gauge-free stiffnesses (s_rigid * scale, s_soft * scale) and of
kappa / force_limit / tau, t_glass and offset errors against the true arm. The 1-minute load
average before and after each fit says how much of the wall time was waiting for a core.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numba
import numpy as np

from origami_ros.calibration.arm_file import SensorNoise, load_arm
from origami_ros.calibration.arms import draw_arm
from origami_ros.calibration.fit import fit_arm
from origami_ros.calibration.model import ArmParams
from origami_ros.calibration.plan import make_plan
from origami_ros.calibration.synthetic import simulate_recording


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser()
    ap.add_argument('--seeds', type=int, nargs='+', default=[0, 1])
    ap.add_argument('--out', default='docs/calibration/bench.json')
    a = ap.parse_args(argv)
    nominal = load_arm()
    plan = make_plan(nominal)
    ap_ = ArmParams(nominal.n_modules)
    rows = []
    for k in a.seeds:
        true = replace(draw_arm(np.random.default_rng(2000 + k)),
                       sensors=SensorNoise(0.5, 0.5, 0.02))
        rec = simulate_recording(plan, true, seed=k)
        load0 = os.getloadavg()[0]
        w0, c0 = time.perf_counter(), time.process_time()
        res = fit_arm([rec], nominal, allow_unidentifiable=True)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        f = dict(zip(ap_.names, res.values))
        t = dict(zip(ap_.names, ap_.values(true)))
        sf, st = np.asarray(res.arm.stiffness_scale), np.asarray(true.stiffness_scale)
        joint = max(float(np.max(np.abs(f[x] * sf / (t[x] * st) - 1))) for x in
                    ('thermal.s_rigid', 'thermal.s_soft'))
        rows.append({'seed': k, 'fit_wall_s': round(wall, 1), 'fit_cpu_s': round(cpu, 1),
                     'load_avg_1min': [round(load0, 1), round(os.getloadavg()[0], 1)],
                     'numba_threads': numba.get_num_threads(),
                     'nfev': res.nfev, 'windows': rec.n_windows,
                     'heldout_rmse_mm': res.heldout_rmse_mm, 'noise_floor_mm': res.noise_floor_mm,
                     'unidentifiable': len(res.unidentifiable),
                     'max_joint_stiffness_rel_err': joint,
                     'max_rel_err_kappa_fl_tau': max(abs(f[x] / t[x] - 1) for x in (
                         'model.kappa', 'model.force_limit', 'thermal.tau')),
                     't_glass_err_c': f['thermal.t_glass'] - t['thermal.t_glass'],
                     'max_offset_err_mm': float(np.max(np.abs(
                         np.asarray(res.arm.tendon_offset_mm) - true.tendon_offset_mm)))})
        print(json.dumps(rows[-1]), flush=True)
    out = {'command': 'python benchmarks/bench_calibration.py ' + ' '.join(argv or sys.argv[1:]),
           'plan_windows': plan.n_windows, 'plan_minutes': round(plan.duration_s / 60, 2),
           'cpus': os.cpu_count(), 'load_avg_at_end': os.getloadavg()[0], 'rows': rows}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
