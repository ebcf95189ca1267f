"""``origami-calibrate``: fit one arm's file to recordings of it (docs/calibration.md).

    origami-calibrate plan   --arm-config FILE --out PLAN.yaml
    origami-calibrate record --plan PLAN.yaml --arm-config FILE --out DIR
                             [--backend sim|emulated|hardware [--port P --heater-port H]]
    origami-calibrate fit    DIR [--arm-config START] --out FITTED.yaml [--json]

``plan`` writes an excitation plan (:mod:`origami_ros.calibration.plan`) and the proof that it
identifies the arm file (the singular values of the fit's Jacobian on the plan, with and without
tensions). ``record`` runs a plan through the ROS graph (the backend's arm node: ``sim_node``
running the arm file, ``hardware_node`` on the device emulators running it, or on the real
devices at ``--port`` / ``--heater-port`` with the arm file given; the ``episode_recorder``
recording its topics plus ``calibration_step`` and ``/diagnostics``, and a plan runner
publishing the heater setpoints and tendon commands) into one MCAP file.
``fit`` fits the recordings (:mod:`origami_ros.calibration.fit`), prints the report (``--json``:
one line), writes the fitted arm file and the residual plots.

Exit status: 0 done; 1 the fit ran but is not trustworthy (held-out RMSE above 1.5x the noise
floor); 2 bad input (no recordings, missing topics, a plan that does not match the arm, a file
that cannot be read); 3 the recordings cannot identify some parameters (nothing written unless
``--allow-unidentifiable``); 130 interrupted.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from origami_ros.calibration.arm_file import load_arm

BACKENDS = ('sim', 'emulated', 'hardware')


def _err(msg: str) -> int:
    print(f'origami-calibrate: error: {msg}', file=sys.stderr)
    return 2


# ------------------------------------------------------------------------------------------ plan
def cmd_plan(a: argparse.Namespace) -> int:
    """``plan``: write the plan and its identifiability proof."""
    from origami_ros.calibration.fit import plan_identifiability  # noqa: PLC0415
    from origami_ros.calibration.plan import make_plan  # noqa: PLC0415

    try:
        arm = load_arm(a.arm_config)
        plan = make_plan(arm, name=a.name or f'excitation-{arm.name}', task=a.task,
                         amplitude_mm=a.amplitude, dwell_s=a.dwell, window_s=a.window)
    except (OSError, ValueError) as e:
        return _err(str(e))
    noise = {'tip': a.tip_noise, 'temperature': a.temperature_noise,
             'tension_rel': a.tension_noise, 'displacement': 0.01}
    t0 = time.perf_counter()
    with_t = plan_identifiability(plan, arm, noise, use_tension=True)
    without = plan_identifiability(plan, arm, noise, use_tension=False)
    plan.identifiability = {'with_tensions': with_t, 'without_tensions': without}
    plan.save(a.out)
    out = {'plan': str(a.out), 'episodes': len(plan.episodes), 'windows': plan.n_windows,
           'duration_min': round(plan.duration_s / 60, 2),
           'min_singular_value': round(min(with_t['singular_values']), 3),
           'unidentifiable': with_t['unidentifiable'],
           'unidentifiable_without_tensions': without['unidentifiable'],
           'seconds': round(time.perf_counter() - t0, 1)}
    print(json.dumps(out))
    return 0 if not with_t['unidentifiable'] else 3


# ---------------------------------------------------------------------------------------- record
def cmd_record(a: argparse.Namespace) -> int:
    """``record``: run the plan through the ROS graph."""
    from origami_ros.calibration.plan import load_plan  # noqa: PLC0415

    if a.backend == 'hardware':      # nothing touches hardware without explicit ports and file
        missing = [f for f, v in (('--port', a.port), ('--heater-port', a.heater_port),
                                  ('--arm-config', a.arm_config)) if not v]
        if missing:
            return _err(f'--backend hardware needs {", ".join(missing)}: nothing touches '
                        f'hardware without explicit ports and an arm file (the arm file is the '
                        f'host\'s estimate while recording; the fit does not use it)')
        if a.time_scale != 1.0:
            return _err('--time-scale applies to --backend sim and emulated only')
    elif a.port or a.heater_port:
        return _err(f'--port / --heater-port are for --backend hardware, not {a.backend}')
    try:
        plan = load_plan(a.plan)
        arm = load_arm(a.arm_config)
        if plan.n_modules != arm.n_modules:
            raise ValueError(f'plan {plan.name!r} is for a {plan.n_modules}-module arm, arm '
                             f'file {arm.name!r} has {arm.n_modules} modules')
        if a.episodes:
            plan = plan.subset(a.episodes)
    except (OSError, ValueError) as e:
        return _err(str(e))
    from origami_ros.cli.calibrate_record import record_plan  # noqa: PLC0415

    res = record_plan(plan, arm, a.out, time_scale=a.time_scale, timeout=a.timeout,
                      namespace=a.namespace, seed=a.seed, backend=a.backend,
                      servo_port=a.port, heater_port=a.heater_port,
                      arm_path=a.arm_config or None)
    print(json.dumps(res))
    return int(res.get('exit_code', 1))


# ------------------------------------------------------------------------------------------- fit
def residual_plots(result: object, path: Path) -> Path:
    """Residual plots (PNG): tip error per window, normalised residuals, tension residuals."""
    import matplotlib  # noqa: PLC0415

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415

    recs, preds = result.residuals['recs'], result.residuals['preds']
    fig, ax = plt.subplots(2, 2, figsize=(11, 7))
    off = 0
    for rec, pr in zip(recs, preds):
        e = rec.tip - pr.tip
        idx = off + np.arange(rec.n_windows)
        for mask, col, lab in ((~rec.heldout, 'tab:blue', 'fitting'),
                               (rec.heldout, 'tab:orange', 'held out')):
            ax[0, 0].plot(idx[mask], np.linalg.norm(e[mask], axis=1), '.', ms=3, color=col,
                          label=lab if off == 0 else None)
        ax[0, 1].hist(e[~rec.heldout].ravel(), bins=40, alpha=0.6, color='tab:blue')
        ax[0, 1].hist(e[rec.heldout].ravel(), bins=40, alpha=0.6, color='tab:orange')
        ft = rec.tension - pr.tension
        ax[1, 0].plot(idx, ft, '.', ms=2)
        ax[1, 1].plot(rec.temp_t, (rec.temp - pr.temp).mean(axis=1), '.', ms=2)
        off += rec.n_windows
    ax[0, 0].set(xlabel='window', ylabel='|tip error| mm', title='tip residual per window')
    ax[0, 0].legend()
    ax[0, 1].set(xlabel='tip error per coordinate, mm',
                 title=f'held-out RMSE {result.heldout_rmse_mm or float("nan"):.3f} mm, '
                       f'floor {result.noise_floor_mm or float("nan"):.3f} mm')
    ax[1, 0].set(xlabel='window', ylabel='tension residual (model units/mm)')
    ax[1, 1].set(xlabel='arm time, s', ylabel='mean temperature residual, degC')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def cmd_fit(a: argparse.Namespace) -> int:
    """``fit``: fit, report, write the fitted file and the plots."""
    from origami_ros.calibration.fit import UnidentifiableError, fit_arm  # noqa: PLC0415
    from origami_ros.calibration.mcap_io import read_recording_dir  # noqa: PLC0415

    try:
        start = load_arm(a.arm_config)
        recs = read_recording_dir(a.dir, start.n_modules, start.thermal_params().ambient)
        res = fit_arm(recs, start, use_tension=not a.no_tension,
                      allow_unidentifiable=a.allow_unidentifiable, name=a.name)
    except UnidentifiableError as e:
        if a.json:
            base = e.result.summary() if e.result is not None else {'ok': False}
            print(json.dumps({**base, 'error': str(e)}))
        print(f'origami-calibrate: {e}', file=sys.stderr)
        return 3
    except (OSError, ValueError) as e:
        return _err(str(e))
    out = Path(a.out)
    res.arm.save(out)
    png = residual_plots(res, out.with_suffix('.residuals.png'))
    summary = {**res.summary(), 'fitted_file': str(out), 'plots': str(png)}
    if a.json:
        print(json.dumps(summary))
    else:
        print(f'fitted {summary["arm"]} from {summary["n_windows_fit"]} windows '
              f'({summary["n_windows_heldout"]} held out) in {summary["seconds"]} s')
        for k, v in summary['fitted'].items():
            print(f'  {k:24s} {v:10.4f} +- {summary["stderr"][k]:.4f}   '
                  f'(start {summary["start"][k]:.4f})')
        print(f'held-out tip RMSE {summary["heldout_rmse_mm"]} mm, noise floor '
              f'{summary["noise_floor_mm"]} mm; unidentifiable: '
              f'{summary["unidentifiable"] or "none"}')
        print(f'wrote {out} and {png}')
    h, f = summary['heldout_rmse_mm'], summary['noise_floor_mm']
    return 1 if (h is not None and f and h > 1.5 * f) else 0


def build_parser() -> argparse.ArgumentParser:
    """The command line."""
    ap = argparse.ArgumentParser(prog='origami-calibrate', description=__doc__.split('\n')[0])
    sub = ap.add_subparsers(dest='cmd', required=True)
    p = sub.add_parser('plan', help='write an excitation plan for an arm file')
    p.add_argument('--arm-config', default='', help='arm file the plan is made on (nominal)')
    p.add_argument('--out', required=True)
    p.add_argument('--name', default='')
    p.add_argument('--task', default='', help='keep clear of this task\'s obstacles')
    p.add_argument('--amplitude', type=float, default=45.0, help='largest pull of a sweep, mm')
    p.add_argument('--dwell', type=float, default=0.4, help='hold per command, s')
    p.add_argument('--window', type=float, default=0.3, help='measured tail of a hold, s')
    p.add_argument('--tip-noise', type=float, default=0.5, help='assumed tip noise, mm')
    p.add_argument('--temperature-noise', type=float, default=0.5, help='assumed, degC')
    p.add_argument('--tension-noise', type=float, default=0.02, help='assumed, relative')
    r = sub.add_parser('record', help='run a plan through the ROS graph and record it')
    r.add_argument('--plan', required=True)
    r.add_argument('--arm-config', default='',
                   help='the arm the sim backend (or the device emulators) runs; hardware: the '
                        'host\'s arm file (required)')
    r.add_argument('--out', required=True)
    r.add_argument('--backend', choices=BACKENDS, default='sim',
                   help='sim (sim_node), emulated (hardware_node on the device emulators, as '
                        'origami-bringup --backend emulated) or hardware (needs --port, '
                        '--heater-port, --arm-config)')
    r.add_argument('--port', default=None, help='--backend hardware: the Dynamixel bus')
    r.add_argument('--heater-port', default=None, help='--backend hardware: the heater board')
    r.add_argument('--time-scale', type=float, default=1.0,
                   help='sim and emulated: heating runs this many times faster (tau / k, '
                        'waits / k); the recording says so and the fit rescales its times')
    r.add_argument('--episodes', type=int, default=0,
                   help='record only the first N fitting episodes and one held-out (tests)')
    r.add_argument('--timeout', type=float, default=3600.0)
    r.add_argument('--namespace', default='')
    r.add_argument('--seed', type=int, default=0, help='sensor noise seed of the sim')
    f = sub.add_parser('fit', help='fit an arm file to a recording directory')
    f.add_argument('dir')
    f.add_argument('--arm-config', default='', help='start arm file (default nominal)')
    f.add_argument('--out', required=True)
    f.add_argument('--name', default=None)
    f.add_argument('--json', action='store_true', help='one JSON line')
    f.add_argument('--no-tension', action='store_true', help='fit the shape only')
    f.add_argument('--allow-unidentifiable', action='store_true')
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    a = build_parser().parse_args(argv)
    try:
        return {'plan': cmd_plan, 'record': cmd_record, 'fit': cmd_fit}[a.cmd](a)
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    raise SystemExit(main())
