"""The checkpoint's curve plot is drawn on a Figure of its own, without pyplot (issue 25).

``plot_curve`` used ``pyplot.subplots`` and ``pyplot.close``; it now draws on a
``matplotlib.figure.Figure`` with an Agg canvas (pyplot's import was ~0.2 CPU s of each run's
first checkpoint). What a user gets must not change: the reference below is the former pyplot
code, and the PNG must be the same bytes, with and without evaluations and for an empty curve.
"""
from pathlib import Path

import matplotlib
import numpy as np
import pytest

from origami_ros.cli.train_run import plot_curve


def _pyplot_curve(rows, path, title, evals=None):
    """plot_curve as it was (pyplot), the reference."""
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt  # noqa: PLC0415 - after the backend is chosen
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 3.5))
    if rows:
        a = np.asarray(rows, dtype=float)
        ax.plot(a[:, 0], a[:, 1], lw=1.2)
        ax2.plot(a[:, 0], a[:, 2], lw=1.0, color='0.6',
                 label='training episodes (stochastic policy, sampled designs)')
    if evals:
        t = [e['timesteps'] for e in evals]
        ax2.plot(t, [float(e['success']) for e in evals], 'o-', ms=3, lw=1.0,
                 label='deterministic eval, exact final design')
        if 'dr_success' in evals[0]:
            ax2.plot(t, [e['dr_success'] for e in evals], 's-', ms=3, lw=1.0,
                     label='deterministic eval, randomised arm')
    for a_ in (ax, ax2):
        a_.set_xlabel('environment steps')
        a_.grid(alpha=0.3)
    ax.set_ylabel('mean episode return')
    ax2.set_ylabel('success')
    ax2.set_ylim(-0.05, 1.05)
    ax2.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


ROWS = [(8192 * i, -60.0 + 1.5 * i, min(1.0, 0.03 * i), 40.0 - i, 64) for i in range(1, 30)]
EVALS = [{'timesteps': 100000 * i, 'success': 0.3 * i, 'final_distance_mm': 5.0 / i,
          'dr_success': 0.25 * i} for i in range(1, 4)]


@pytest.mark.parametrize('rows,evals', [(ROWS, EVALS), (ROWS, [{k: v for k, v in e.items()
                                                                   if k != 'dr_success'}
                                                                  for e in EVALS]),
                                        (ROWS, None), ([], [])])
def test_same_png_as_the_pyplot_plot(tmp_path: Path, rows, evals):
    plot_curve(rows, tmp_path / 'new.png', 'one_obstacle / coopt', evals)
    _pyplot_curve(rows, tmp_path / 'old.png', 'one_obstacle / coopt', evals)
    new, old = (tmp_path / 'new.png').read_bytes(), (tmp_path / 'old.png').read_bytes()
    assert new[:8] == b'\x89PNG\r\n\x1a\n' and len(new) > 10000
    assert new == old
