"""``origami-calibrate record`` through the real ROS graph, read back, then ``fit`` on it.

sim_node + episode_recorder + the plan runner (one process); the recording is checked against
the arm file the simulator ran; the fit must refuse (too short a plan), naming what it cannot
fix. Then ``--backend emulated``: hardware_node on the device emulators' process, which runs the
arm file (its force limit is what a cold pull stalls at); ``--backend hardware`` refuses
without ports.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from origami_ros.calibration.arm_file import ArmFile, load_arm
from origami_ros.calibration.mcap_io import REQUIRED_TOPICS, read_recording_dir
from origami_ros.calibration.model import ArmParams, predict
from origami_ros.calibration.plan import Plan, PlanEpisode

ROOT = Path(__file__).resolve().parents[2]


def _short_plan() -> Plan:
    n3 = 15
    cold = [25.0] * n3
    hot = [25.0] * n3
    hot[0:3] = [80.0] * 3
    up = [[5.0 * i, 0.0, 0.0] for i in (1, 2, 3)] + [[10.0, 0.0, 0.0], [5.0, 0.0, 0.0],
                                                     [0.0, 0.0, 0.0]]
    return Plan(name='short', n_modules=5, arm='nominal', episodes=[
        PlanEpisode('cold', cold, 0.0, [[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
        PlanEpisode('module_1', hot, 27.0, up, heldout=True)])


def _record(plan_path: Path, arm_path: Path, out: Path, extra: list[str],
            timeout: float) -> dict:
    """``origami-calibrate record`` in its own process; asserts exit 0, returns its JSON line."""
    run = subprocess.run(
        [sys.executable, '-m', 'origami_ros.cli.calibrate', 'record', '--plan', str(plan_path),
         '--arm-config', str(arm_path), '--out', str(out), *extra, '--timeout', '150'],
        cwd=ROOT, env={**os.environ, 'PYTHONPATH': str(ROOT)}, capture_output=True, text=True,
        timeout=timeout)
    assert run.returncode == 0, run.stderr[-3000:]
    return json.loads(run.stdout.strip().splitlines()[-1])


def test_record_through_ros_and_read_back(tmp_path, capsys):
    arm = ArmFile(name='lab', n_modules=5, model={'kappa': 0.55, 'force_limit': 0.16},
                  stiffness_scale=tuple(np.linspace(0.9, 1.1, 15)),
                  tendon_offset_mm=(1.5, -0.5, 0.0))
    arm_path = arm.save(tmp_path / 'lab.yaml')
    plan_path = _short_plan().save(tmp_path / 'plan.yaml')
    out = tmp_path / 'rec'
    res = _record(plan_path, arm_path, out, ['--time-scale', '10'], timeout=220)
    assert res['windows'] == 8 and res['refused_commands'] == 0

    with AnyReader([out / res['files'][0]]) as r:
        topics = {c.topic for c in r.connections}
    assert {f'/{t}' for t in REQUIRED_TOPICS} <= topics
    assert {'/tendon_command', '/vsj_stiffness', '/collision'} <= topics   # the recorder's own

    recs = read_recording_dir(out, 5, 25.0)
    rec = recs[0]
    assert rec.n_windows == 8 and rec.heldout.sum() == 6 and rec.meta['skipped_windows'] == 0
    assert np.allclose(rec.command[:2], [[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    # the simulator ran the arm file: its own model predicts the recording (the joints sit on
    # the plateaus, where timing does not matter), the nominal file does not
    nominal = load_arm()
    ap = ArmParams(5)
    mine = predict(ap, ap.theta(arm), rec, nominal, jacobian=False)
    nom = predict(ap, ap.theta(nominal), rec, nominal, jacobian=False)
    assert np.abs(mine.tip - rec.tip).max() < 0.05
    assert np.abs(mine.tension - rec.tension).max() < 1e-3
    assert np.abs(nom.tip - rec.tip).max() > 0.5
    # the cold pull stalls at the arm file's force limit, not the nominal one
    assert rec.tension[0, 0] == pytest.approx(0.16, rel=1e-3)

    # (in this process: the fit needs no ROS, and a second interpreter costs its start-up)
    from origami_ros.cli.calibrate import main as calibrate  # noqa: PLC0415
    code = calibrate(['fit', str(out), '--out', str(tmp_path / 'fitted.yaml'), '--json'])
    assert code == 3
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep['error'] and 'stiffness_scale' in rep['error']
    assert not (tmp_path / 'fitted.yaml').exists()


def test_record_emulated_through_the_hardware_backend(tmp_path):
    arm = ArmFile(name='bench', n_modules=5, model={'force_limit': 0.17},
                  tendon_offset_mm=(0.0, 0.0, 0.0))
    arm_path = arm.save(tmp_path / 'bench.yaml')
    cold = [25.0] * 15
    plan = Plan(name='cold', n_modules=5, arm='nominal', episodes=[
        PlanEpisode('cold', cold, 0.0, [[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]]),
        PlanEpisode('cold_heldout', cold, 0.0, [[0.0, 5.0, 0.0], [0.0, 0.0, 0.0]],
                    heldout=True)])
    plan_path = plan.save(tmp_path / 'plan.yaml')
    out = tmp_path / 'rec'
    res = _record(plan_path, arm_path, out, ['--backend', 'emulated'], timeout=240)
    assert res['backend'] == 'emulated' and res['windows'] == 4
    with AnyReader([out / res['files'][0]]) as r:
        topics = {c.topic for c in r.connections}
        diag = [c for c in r.connections if c.topic == '/diagnostics']
        n_diag = sum(1 for _ in r.messages(connections=diag))
    assert {f'/{t}' for t in REQUIRED_TOPICS} <= topics
    assert {'/tendon_command', '/vsj_stiffness', '/collision', '/tip_source'} <= topics
    assert n_diag > 0                              # the hardware node's device statuses
    rec = read_recording_dir(out, 5, 25.0)[0]
    assert rec.meta['backend'] == 'emulated' and rec.n_windows >= 2
    # the emulated arm is the arm file's: a cold pull stalls at its force limit (0.17, nominal
    # 0.15), and the tendon that was not pulled carries nothing
    pulled = rec.command[:, 0] > 1.0
    assert pulled.any()
    assert rec.tension[pulled, 0] == pytest.approx(0.17, rel=0.02)


def test_record_hardware_refuses_without_ports(tmp_path, capsys):
    from origami_ros.cli.calibrate import main as calibrate  # noqa: PLC0415
    code = calibrate(['record', '--plan', str(tmp_path / 'none.yaml'), '--out',
                      str(tmp_path / 'rec'), '--backend', 'hardware'])
    err = capsys.readouterr().err
    assert code == 2
    assert '--port' in err and '--heater-port' in err and '--arm-config' in err
    assert not (tmp_path / 'rec').exists()
