"""Export checkpoints' policies to ``policy_numpy.npz`` and check them against SB3.

    python tools/export_policy.py                      # every checkpoint under checkpoints/
    python tools/export_policy.py DIR [DIR ...]        # these checkpoints
    python tools/export_policy.py --check-only ...     # compare, write nothing
    python tools/export_policy.py --out docs/policy_export.json

For each checkpoint: :func:`origami_ros.coopt.numpy_policy.export_checkpoint` (torch), then the
checks of ``test/unit/test_policy_export.py``: on 1,000 observations of the training distribution
(the normalisation mean + 1 std x N(0, 1)) the numpy action against SB3's deterministic action
(``LoadedPolicy.act``), largest absolute difference at most 1e-6 (``max_abs_diff``); in float64
against SB3's own modules cast to double, on those and 1,000 far-tail observations (3 std,
clipped entries), at most 1e-9 (the same function). Also reported: the float32 difference on
the tails and how much SB3 differs from itself there (a batch against one observation at a
time): float32 rounding of the same size. Prints one JSON line per checkpoint and writes them
all to ``--out``. Exit status 1 if a checkpoint fails the float64 check or differs from SB3 by
more than 4e-6 in float32 (``within_1e-6`` says whether it met 1e-6).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from origami_ros.coopt.checkpoint import (  # noqa: E402
    LoadedPolicy,
    is_complete,
    load_policy,
)
from origami_ros.coopt.numpy_policy import (  # noqa: E402
    EXPORT_NAME,
    NumpyPolicy,
    export_checkpoint,
)

TOLERANCE = 1e-6


def observations(policy: LoadedPolicy, n: int = 1000, seed: int = 0,
                 spread: float = 1.0) -> np.ndarray:
    """``n`` raw observations: the normalisation mean + ``spread`` std x N(0, 1) per entry.

    ``spread`` 1: the training distribution (an entry that never varied stays at its value);
    3: far tails, where normalised entries reach the clip (+-10) and hidden units grow large.
    """
    rms = policy.vecnorm.obs_rms
    rng = np.random.default_rng(seed)
    std = np.sqrt(np.asarray(rms.var))
    return (np.asarray(rms.mean) + spread * std * rng.standard_normal((n, len(std)))
            ).astype(np.float32)


def torch_double_actions(sb3: LoadedPolicy, npol: NumpyPolicy, obs: np.ndarray) -> np.ndarray:
    """SB3's actor in float64 (its own modules, cast to double) on ``obs``: the exact function."""
    import copy  # noqa: PLC0415

    import torch  # noqa: PLC0415
    pol = copy.deepcopy(sb3.model.policy).double()
    x = torch.as_tensor(npol.normalize(obs).astype(np.float64))
    with torch.no_grad():
        a = pol.action_net(pol.mlp_extractor.forward_actor(x)).numpy()
    return np.clip(np.clip(a, npol.low, npol.high), -1.0, 1.0)


def compare(ck: Path, n: int = 1000) -> dict:
    """The checks (module docstring) of one exported checkpoint."""
    sb3 = load_policy(ck)
    npol = NumpyPolicy.load(ck / EXPORT_NAME)
    obs = observations(sb3, n)
    err = float(np.max(np.abs(npol.act(obs) - sb3.act(obs))))
    tails = observations(sb3, n, spread=3.0)
    err_tails = float(np.max(np.abs(npol.act(tails) - sb3.act(tails))))
    sb3_self = max(float(np.max(np.abs(sb3.act(o) - a)))
                   for o, a in zip(tails[:100], sb3.act(tails[:100])))
    npol64 = NumpyPolicy.load(ck / EXPORT_NAME)
    npol64.dtype = np.float64
    both = np.concatenate([obs, tails])
    err64 = float(np.max(np.abs(npol64.act(both) - torch_double_actions(sb3, npol, both))))
    return {'checkpoint': str(ck.relative_to(ROOT) if ck.is_relative_to(ROOT) else ck),
            'observations': n, 'max_abs_diff': err, 'within_1e-6': bool(err <= TOLERANCE),
            'ok': bool(err64 <= 1e-9 and err <= 4 * TOLERANCE),
            'max_abs_diff_float64_vs_torch_double': err64,
            'max_abs_diff_tails_3std': err_tails,
            'sb3_batch_vs_single_tails': sb3_self}


def main(argv: list[str] | None = None) -> int:
    """Command line (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('checkpoints', nargs='*')
    ap.add_argument('--check-only', action='store_true')
    ap.add_argument('--out', default=None)
    a = ap.parse_args(argv)
    cks = [Path(c).resolve() for c in a.checkpoints] or sorted(
        p for p in (ROOT / 'checkpoints').glob('*/*') if p.is_dir() and is_complete(p))
    rows, ok = [], True
    for ck in cks:
        if not a.check_only:
            export_checkpoint(ck)
        row = compare(ck)
        ok &= row['ok']
        rows.append(row)
        print(json.dumps(row), flush=True)
    if a.out:
        Path(a.out).write_text(json.dumps({'command': 'python tools/export_policy.py'
                                           + (' --check-only' if a.check_only else '')
                                           + f' --out {a.out}', 'tolerance': TOLERANCE,
                                           'results': rows}, indent=2) + '\n')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
