"""The deployed policy without torch equals SB3's deterministic action (issue 23).

``policy_numpy.npz`` (``origami_ros.coopt.numpy_policy``) of the shipped checkpoints that the
nodes use by default: current (exported from the policy.zip / vecnormalize.pkl beside it), equal
to SB3's deterministic action to 1e-6 on 1,000 observations of the training distribution, and
the same function as SB3's modules (float64 against torch in double precision, 1e-9, on those
and on 1,000 far-tail observations whose normalised entries reach the clip). The numpy loader
and the policy node's module import no torch.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from origami_ros.coopt.checkpoint import load_policy
from origami_ros.coopt.numpy_policy import (
    EXPORT_NAME,
    NumpyPolicy,
    export_policy,
    load_inference_policy,
    source_hash,
)

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / 'tools'))
import export_policy as tool  # noqa: E402

SHIPPED = ['one_obstacle/coopt', 'one_obstacle/any_goal']


@pytest.mark.parametrize('name', SHIPPED)
def test_shipped_export_is_current_and_equals_sb3(name):
    ck = REPO / 'checkpoints' / name
    pol, kind = load_inference_policy(ck)
    assert kind == 'numpy' and isinstance(pol, NumpyPolicy), 'stale or missing export'
    row = tool.compare(ck, n=1000)
    assert row['max_abs_diff'] <= 1e-6, row
    assert row['max_abs_diff_float64_vs_torch_double'] <= 1e-9, row
    # the float32 difference is rounding: no larger than SB3's own batch-vs-single one (x2)
    assert row['max_abs_diff_tails_3std'] <= max(2 * row['sb3_batch_vs_single_tails'], 1e-6)


def test_export_round_trip_and_staleness(tmp_path):
    """A fresh export loads; a changed policy.zip makes it stale (SB3 is used, with a warning)."""
    import shutil  # noqa: PLC0415
    src = REPO / 'checkpoints' / 'one_obstacle' / 'coopt'
    ck = tmp_path / 'ck'
    shutil.copytree(src, ck)
    (ck / EXPORT_NAME).unlink()
    sb3 = load_policy(ck)
    export_policy(sb3.model, sb3.vecnorm, ck / EXPORT_NAME, source_hash(ck))
    pol, kind = load_inference_policy(ck, n_modules=5)
    assert kind == 'numpy' and pol.obs_size == sb3.obs_size and pol.task == sb3.task
    obs = tool.observations(sb3, 200)
    np.testing.assert_allclose(pol.act(obs), sb3.act(obs), atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match='NaN'):
        pol.act(np.full(sb3.obs_size, np.nan))
    with pytest.raises(ValueError, match='entries'):
        pol.act(np.zeros(sb3.obs_size + 1))
    with pytest.raises(ValueError, match='5-module arm, this arm has 4'):
        load_inference_policy(ck, n_modules=4)
    with open(ck / 'policy.zip', 'ab') as f:        # a retrained policy: the export is stale
        f.write(b'\0')
    said = []
    _, kind = load_inference_policy(ck, warn=said.append)
    assert kind == 'sb3' and 'stale' in said[0] and 'tools/export_policy.py' in said[0]


def test_numpy_policy_and_policy_node_import_no_torch():
    code = ('import sys\n'
            'import origami_ros.nodes.policy_node\n'
            'from origami_ros.coopt.numpy_policy import load_inference_policy\n'
            'p, kind = load_inference_policy("checkpoints/one_obstacle/any_goal")\n'
            'p.act([0.0] * p.obs_size)\n'
            'bad = sorted(m for m in sys.modules if m.split(".")[0] in '
            '("torch", "stable_baselines3", "gymnasium"))\n'
            'print(kind, bad)\n')
    p = subprocess.run([sys.executable, '-c', code], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip() == 'numpy []', p.stdout
