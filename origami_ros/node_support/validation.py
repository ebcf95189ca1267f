"""Validation of array inputs (``std_msgs/Float64MultiArray`` data) and NaN guards (no rclpy)."""
from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

__all__ = ['ArrayCheck', 'validate_array', 'finite_or', 'pose_position', 'per_joint_count_error']


class ArrayCheck(NamedTuple):
    """Result of :func:`validate_array`.

    Attributes:
        array: the values as a fresh float64 array, or None when rejected.
        reason: ``''`` when valid, else what was wrong (and whether it was clamped).
        kind: ``ok``, ``type`` (not numbers), ``length``, ``nan``, ``inf`` or ``range``: a
            stable key for rate-limited warnings.
    """

    array: np.ndarray | None
    reason: str
    kind: str


def validate_array(data: Any, length: int | None = None, lo: float | None = None,
                   hi: float | None = None, *, clamp: bool = False, name: str = 'input',
                   unit: str = '') -> ArrayCheck:
    """Validate the data of a ``Float64MultiArray`` (or any sequence of numbers).

    Args:
        data: the message (its ``data`` is used) or a sequence.
        length: required length, or None.
        lo: smallest allowed value (inclusive), or None.
        hi: largest allowed value (inclusive), or None.
        clamp: out-of-range (finite) values are clamped into ``[lo, hi]`` and accepted, with a
            reason describing the clamping.
        name: what is validated, used in the reason (``'tendon_command'``).
        unit: unit shown in the reason.

    Returns:
        ``(array, '', 'ok')`` when valid; ``(array, reason, 'range')`` when accepted after
        clamping; ``(None, reason, kind)`` when rejected.
    """
    if hasattr(data, 'data') and not isinstance(data, (np.ndarray, list, tuple)):
        data = data.data
    u = f' {unit}' if unit else ''
    try:
        arr = np.array(data, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        return ArrayCheck(None, f'{name}: not an array of numbers', 'type')
    if length is not None and arr.size != length:
        return ArrayCheck(None, f'{name}: expected {length} values, got {arr.size}', 'length')
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = np.flatnonzero(bad)
        kinds = sorted({'NaN' if np.isnan(arr[i]) else 'infinity' for i in idx})
        return ArrayCheck(None, f'{name}: {" and ".join(kinds)} at index {_idx(idx)} '
                                f'(all values must be finite)',
                          'nan' if 'NaN' in kinds else 'inf')
    out_lo = arr < lo if lo is not None else np.zeros(arr.shape, bool)
    out_hi = arr > hi if hi is not None else np.zeros(arr.shape, bool)
    if out_lo.any() or out_hi.any():
        idx = np.flatnonzero(out_lo | out_hi)
        lo_s = '-inf' if lo is None else repr(float(lo))
        hi_s = 'inf' if hi is None else repr(float(hi))
        rng = f'[{lo_s}, {hi_s}]'
        vals = ', '.join(f'{arr[i]:g}' for i in idx[:6])
        why = f'{name}: value(s) {vals}{u} at index {_idx(idx)} outside {rng}{u}'
        if not clamp:
            return ArrayCheck(None, why, 'range')
        arr = np.clip(arr, -np.inf if lo is None else lo, np.inf if hi is None else hi)
        return ArrayCheck(arr, why + ', clamped', 'range')
    return ArrayCheck(arr, '', 'ok')


def _idx(idx: np.ndarray) -> str:
    s = ', '.join(str(int(i)) for i in idx[:8])
    return s + (', ...' if idx.size > 8 else '')


def finite_or(arr: np.ndarray, fallback: np.ndarray | float) -> np.ndarray:
    """``arr`` where finite, else ``fallback`` (the last line of defence: never publish NaN).

    Args:
        arr: values, any shape.
        fallback: replacement values, broadcastable to ``arr``.

    Returns:
        A float64 array of ``arr``'s shape.
    """
    arr = np.asarray(arr, dtype=np.float64)
    ok = np.isfinite(arr)
    if ok.all():
        return arr
    return np.where(ok, arr, np.broadcast_to(fallback, arr.shape))


def pose_position(position: Any, frame_id: str, expected_frame: str, limit_m: float,
                  name: str) -> ArrayCheck:
    """Validate a pose's position (m) and frame (a ``PoseStamped`` on a node's input).

    Args:
        position: the position's ``[x, y, z]``, m.
        frame_id: the message's ``header.frame_id`` (empty: the expected frame).
        expected_frame: the node's frame (its ``frame_id`` parameter).
        limit_m: the largest allowed magnitude of each coordinate, m.
        name: the topic's resolved name, used in the reason.

    Returns:
        ``(array (3,), '', 'ok')`` when valid; ``(None, reason, kind)`` when rejected, ``kind``
        ``frame`` for a wrong frame (checked after the numbers).
    """
    arr, why, kind = validate_array(position, 3, -limit_m, limit_m, name=f'{name} position',
                                    unit='m')
    if arr is None:
        return ArrayCheck(None, why, kind)
    if frame_id and frame_id != expected_frame:
        return ArrayCheck(None, f'{name} in frame {frame_id!r}, expected {expected_frame!r}',
                          'frame')
    return ArrayCheck(arr, '', 'ok')


def per_joint_count_error(name: str, values: Any, n_modules: int) -> str | None:
    """Why a per-joint parameter (1 value for all, or 3N) has the wrong count, or None.

    Empty is allowed (the parameter unset).
    """
    nv = 3 * n_modules
    if len(values) not in (0, 1, nv):
        return (f'{name} = {values} refused: need 1 or 3*n_modules = {nv} values, got '
                f'{len(values)}')
    return None
