"""JointState contents -> model quantities (no rclpy).

The nodes hand over a message's ``name`` / ``position`` / ``effort`` lists; joints are matched by
name (``tendon_<k>``, ``tendon_<k>_command``, ``vsj_<module>_<face>``), so their order in the
message does not matter, and bad input raises a ``ValueError`` that says what is wrong.
"""
from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np

__all__ = ['chords_from_angles', 'parse_joint_states', 'parse_applied_command', 'tendon_state']

_VSJ = re.compile(r'^vsj_(\d+)_([123])$')


def chords_from_angles(gamma: np.ndarray, b_ini: float) -> np.ndarray:
    """Chords ``b = b_ini cos(gamma / 2)`` (mm) of fold angles ``gamma`` (rad), same shape."""
    return float(b_ini) * np.cos(0.5 * np.asarray(gamma, dtype=np.float64))


def parse_joint_states(names: Sequence[str], positions: Sequence[float],
                       n_modules: int) -> tuple[np.ndarray, np.ndarray]:
    """Tendon displacements and fold angles of a JointState, matched by name.

    Joints ``tendon_1..3`` and ``vsj_<module>_<face>``, so the order in the message does not
    matter.

    Args:
        names: the message's ``name``.
        positions: its ``position``.
        n_modules: N.

    Returns:
        ``(tendon displacements (3,) as given, fold angles (N, 3) rad)``.

    Raises:
        ValueError: saying what is wrong (missing joint, length mismatch, NaN/infinity, fold
            angle outside [0, pi]).
    """
    names = list(names)
    pos = np.asarray(list(positions), dtype=np.float64)
    if len(names) != pos.size:
        raise ValueError(f'{len(names)} names but {pos.size} positions')
    idx = {nm: i for i, nm in enumerate(names)}
    tendons = np.empty(3)
    for k in range(3):
        i = idx.get(f'tendon_{k + 1}')
        if i is None:
            raise ValueError(f'no joint tendon_{k + 1}')
        tendons[k] = pos[i]
    gamma = np.empty((n_modules, 3))
    missing = []
    for j in range(n_modules):
        for k in range(3):
            i = idx.get(f'vsj_{j + 1}_{k + 1}')
            if i is None:
                missing.append(f'vsj_{j + 1}_{k + 1}')
                continue
            gamma[j, k] = pos[i]
    if missing:
        more = [nm for nm in names if _VSJ.match(nm)]
        extra = f' (the message has {len(more)} VSJs: another arm?)' if more else ''
        raise ValueError(f'missing joint(s) {", ".join(missing[:4])}'
                         f'{", ..." if len(missing) > 4 else ""}{extra}')
    if not (np.isfinite(tendons).all() and np.isfinite(gamma).all()):
        raise ValueError('NaN or infinity in positions')
    if np.any(gamma < -1e-9) or np.any(gamma > math.pi + 1e-9):
        raise ValueError('fold angle outside [0, pi] rad')
    return tendons, np.clip(gamma, 0.0, math.pi)


def parse_applied_command(names: Sequence[str], positions: Sequence[float],
                          d_max: float | None = None) -> np.ndarray:
    """The command the arm applies (``tendon_<k>_command`` joints of a JointState), as given.

    An applied command outside ``[0, d_max]`` is bad input: no command can then be both in the
    range and within the step limit of it (the re-synchronisation rule).

    Args:
        names: joint names.
        positions: joint positions.
        d_max: the commands' range ``[0, d_max]``, the message's units (m); None: only
            negative values are refused.

    Returns:
        The applied command, shape (3,), in the message's units (m).

    Raises:
        ValueError: a joint is missing, not finite or outside ``[0, d_max]``.
    """
    idx = {nm: i for i, nm in enumerate(names)}
    out = np.empty(3)
    for k in range(3):
        i = idx.get(f'tendon_{k + 1}_command')
        if i is None or i >= len(positions):
            raise ValueError(f'no joint tendon_{k + 1}_command (the command the arm applies)')
        out[k] = positions[i]
    if not np.isfinite(out).all():
        raise ValueError('NaN or infinity in tendon_<k>_command')
    tol = 1e-9                          # m: a command in range, after a float round trip
    hi = math.inf if d_max is None else float(d_max)
    bad = [k + 1 for k in range(3) if out[k] < -tol or out[k] > hi + tol]
    if bad:
        rng = '[0, inf)' if d_max is None else f'[0, {hi:g}]'
        raise ValueError(f'tendon_<k>_command {np.round(out, 6).tolist()} outside {rng} '
                         f'(tendon(s) {bad})')
    return np.clip(out, 0.0, hi)


def tendon_state(names: Sequence[str], positions: Sequence[float],
                 efforts: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Tendon displacements and tensions from a JointState, matched by name.

    Args:
        names: joint names (``tendon_1..3`` are used; order free).
        positions: positions, m for tendons.
        efforts: efforts, tension for tendons.

    Returns:
        ``(displacement (3,) m, tension (3,))``.

    Raises:
        ValueError: a tendon is missing or has no finite position and effort.
    """
    idx = {nm: i for i, nm in enumerate(names)}
    pos, eff = list(positions), list(efforts)
    disp, ten = np.empty(3), np.empty(3)
    for k in range(3):
        nm = f'tendon_{k + 1}'
        i = idx.get(nm)
        if i is None:
            raise ValueError(f'no joint {nm}')
        d = pos[i] if i < len(pos) else math.nan
        t = eff[i] if i < len(eff) else math.nan
        if not (math.isfinite(d) and math.isfinite(t)):
            raise ValueError(f'no finite position/effort for {nm}')
        disp[k], ten[k] = d, t
    return disp, ten
