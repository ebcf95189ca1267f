"""Reading calibration recordings into :class:`~origami_ros.calibration.data.Recording`.

The directory ``origami-calibrate record`` writes. No rclpy (``rosbags`` reads MCAP).

A recording directory holds ``recording.yaml`` (plan name, arm, backend, ``time_scale``,
``ambient``, the MCAP files in order), ``plan.yaml`` (the plan recorded) and the MCAP files of the
episode recorder. The fit needs these topics (relative names, any namespace):

* ``calibration_step`` (std_msgs/msg/Int32MultiArray ``[episode, step, heldout, open]``): the
  runner opens (``open = 1``) and closes (0) each measurement window;
* ``tip_pose`` (geometry_msgs/msg/PoseStamped, m), ``joint_states`` (``tendon_k`` position m =
  achieved displacement, effort = tension; ``tendon_k_command`` position = applied command);
* ``vsj_temperature`` and ``vsj_heater_setpoints`` (std_msgs/msg/Float64MultiArray, °C).

Every time is the publication time (one clock; :func:`_read_mcap`), multiplied by ``time_scale``.

A recording of the hardware backend (``hardware_node``, real or emulated devices) also has
``tip_source``: while the tracker was stale the node published its model's estimate as the tip,
which is the host's arm file and not a measurement; when any tip came from the ``tracker``, the
tips whose nearest ``tip_source`` is not ``tracker`` are left out (``meta['model_tips']`` counts
them). A simulator's tips (``model`` throughout) are its measurements and are all kept.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from .data import CHANNELS, Recording, Scatter

__all__ = ['read_recording_dir', 'REQUIRED_TOPICS', 'RecordingError']

REQUIRED_TOPICS = ('calibration_step', 'tip_pose', 'joint_states', 'vsj_temperature',
                   'vsj_heater_setpoints')
OPTIONAL = ('tip_source',)
TEMP_PERIOD_S = 0.5   # at most one temperature sample per this much arm time


class RecordingError(ValueError):
    """A recording the fit cannot use (the message says what is missing)."""


def _base(topic: str) -> str:
    return topic.rstrip('/').rsplit('/', 1)[-1]


def _read_mcap(path: Path) -> dict[str, list]:
    """``{topic base name: [(time s, message), ...]}`` of the topics the fit reads.

    The time is the message's publication time (the MCAP ``publish_time`` the recorder takes
    from the publisher's source timestamp), its log time where that is 0: on a loaded machine
    the recorder may take seconds to log a fast topic's backlog (an arm node that publishes from
    its own device thread), while the runner's ``calibration_step`` comes at once, so log times
    would shift the states against the windows.
    """
    from mcap.reader import make_reader  # noqa: PLC0415
    from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415

    store = get_typestore(Stores.LATEST)
    msgs: dict[str, list] = {}
    try:
        with open(path, 'rb') as f:
            for schema, channel, m in make_reader(f).iter_messages():
                base = _base(channel.topic)
                if base not in REQUIRED_TOPICS + OPTIONAL or schema is None:
                    continue
                t = (m.publish_time or m.log_time) * 1e-9
                msgs.setdefault(base, []).append((t, store.deserialize_cdr(m.data,
                                                                           schema.name)))
    except Exception as e:  # the readers raise several kinds for a broken file
        raise RecordingError(f'{path}: not a readable MCAP recording ({e})') from e
    for v in msgs.values():
        v.sort(key=lambda x: x[0])
    return msgs


def _measured_tips(msgs: dict, k: float) -> tuple[np.ndarray, np.ndarray, int]:
    """The tip poses' times (s, scaled by ``k``), positions (mm), and how many were left out.

    Only the tracker's when ``tip_source`` says the tracker was used (module docstring).
    """
    tip_t = np.array([t * k for t, _ in msgs['tip_pose']])
    tip = np.array([[m.pose.position.x, m.pose.position.y, m.pose.position.z]
                    for _, m in msgs['tip_pose']]) * 1e3
    model_tips = 0
    src = msgs.get('tip_source') or []
    if any(m.data == 'tracker' for _, m in src):     # measured tips only (module docstring)
        st = np.array([t * k for t, _ in src])
        tracked = np.array([m.data == 'tracker' for _, m in src])
        j = np.clip(np.searchsorted(st, tip_t), 1, len(st) - 1) if len(st) > 1 else \
            np.zeros(len(tip_t), int)
        if len(st) > 1:
            j = np.where(np.abs(st[j - 1] - tip_t) <= np.abs(st[j] - tip_t), j - 1, j)
        keep_tip = tracked[j]
        model_tips = int((~keep_tip).sum())
        tip_t, tip = tip_t[keep_tip], tip[keep_tip]
    return tip_t, tip, model_tips


def _joint_states(msgs: dict, k: float, path: Path) -> tuple[np.ndarray, ...]:
    """Times (s), displacements (mm), tensions and commands (mm) of the joint states."""
    js_t, js_d, js_f, js_c = [], [], [], []
    for t, m in msgs['joint_states']:
        names = list(m.name)
        try:
            i = [names.index(f'tendon_{j}') for j in (1, 2, 3)]
            c = [names.index(f'tendon_{j}_command') for j in (1, 2, 3)]
        except ValueError:
            continue
        pos, eff = np.asarray(m.position, float), np.asarray(m.effort, float)
        js_t.append(t * k)
        js_d.append(pos[i] * 1e3)
        js_f.append(eff[i] if eff.size == pos.size else np.zeros(3))
        js_c.append(pos[c] * 1e3)
    if not js_t:
        raise RecordingError(f'{path}: joint_states without tendon_1..3 and tendon_k_command')
    return tuple(map(np.asarray, (js_t, js_d, js_f, js_c)))


def _windows(msgs: dict, k: float) -> list[tuple[tuple[int, int], float, float, int]]:
    """The measurement windows ``calibration_step`` opens and closes: ``(key, t0, t1, held)``."""
    opened: dict[tuple[int, int], tuple[float, int]] = {}
    wins = []
    for t, m in msgs['calibration_step']:
        d = list(m.data)
        if len(d) < 4:
            continue
        key = (int(d[0]), int(d[1]))
        if d[3]:
            opened[key] = (t * k, int(d[2]))
        elif key in opened:
            t0, held = opened.pop(key)
            wins.append((key, t0, t * k, held))
    return wins


def read_recording_file(path: Path, n_modules: int, ambient: float, time_scale: float = 1.0,
                        name: str | None = None, meta: dict | None = None) -> Recording:
    """One MCAP file of a plan run as a :class:`Recording`.

    Raises:
        RecordingError: a needed topic is missing, or no complete window.
    """
    msgs = _read_mcap(path)
    missing = [t for t in REQUIRED_TOPICS if not msgs.get(t)]
    if missing:
        raise RecordingError(f'{path}: recording without the topics {missing} the fit needs '
                             f'(record it with origami-calibrate record)')
    n3 = 3 * n_modules
    k = float(time_scale)
    sp = [(t * k, np.asarray(m.data, float)) for t, m in msgs['vsj_heater_setpoints']]
    sp = [(t, v) for t, v in sp if v.size == n3]
    if not sp:
        raise RecordingError(f'{path}: heater setpoints are not {n3} values: not a '
                             f'{n_modules}-module arm')
    dedup = [sp[0]]
    for t, v in sp[1:]:
        if not np.array_equal(v, dedup[-1][1]):
            dedup.append((t, v))
    temps = [(t * k, np.asarray(m.data, float)) for t, m in msgs['vsj_temperature']]
    temps = [(t, v) for t, v in temps if v.size == n3]
    tip_t, tip, model_tips = _measured_tips(msgs, k)
    js_t, js_d, js_f, js_c = _joint_states(msgs, k, path)
    has_tension = bool(np.any(js_f != 0.0))
    wins = _windows(msgs, k)
    scatter = {c: Scatter() for c in CHANNELS}
    W = {x: [] for x in ('t', 'episode', 'heldout', 'command', 'tip', 'tension', 'displacement',
                         'n')}
    skipped = 0
    tt = np.array([t for t, _ in temps])
    tv = np.array([v for _, v in temps]) if temps else np.zeros((0, n3))
    for (ep, _step), t0, t1, held in wins:
        a = (tip_t >= t0) & (tip_t <= t1)
        b = (js_t >= t0) & (js_t <= t1)
        if a.sum() < 2 or b.sum() < 2:
            skipped += 1
            continue
        cmds = js_c[b]
        if np.ptp(cmds, axis=0).max() > 1e-6:     # the command changed inside the window
            skipped += 1
            continue
        scatter['tip'].add(tip[a])
        scatter['tension_rel'].add(js_f[b], rel_to=js_f[b].mean(axis=0))
        scatter['displacement'].add(js_d[b])
        c = (tt >= t0) & (tt <= t1)
        if c.sum() >= 2:
            scatter['temperature'].add(tv[c])
        W['t'].append(0.5 * (t0 + t1))
        W['episode'].append(ep)
        W['heldout'].append(bool(held))
        W['command'].append(cmds[0])
        W['tip'].append(tip[a].mean(axis=0))
        W['tension'].append(js_f[b].mean(axis=0))
        W['displacement'].append(js_d[b].mean(axis=0))
        W['n'].append(min(int(a.sum()), int(b.sum())))
    if not W['t']:
        raise RecordingError(f'{path}: no complete measurement window (calibration_step open '
                             f'and close with tip poses and joint states between them)')
    keep, last = [], -np.inf
    for i, t in enumerate(tt):
        if t - last >= TEMP_PERIOD_S:
            keep.append(i)
            last = t
    return Recording(name=name or path.name, n_modules=n_modules, ambient=ambient,
                     setpoint_t=np.array([t for t, _ in dedup]),
                     setpoint=np.array([v for _, v in dedup]),
                     temp_t=tt[keep], temp=tv[keep], t=np.array(W['t']),
                     episode=np.array(W['episode']), heldout=np.array(W['heldout']),
                     command=np.array(W['command']), tip=np.array(W['tip']),
                     tension=np.array(W['tension']), displacement=np.array(W['displacement']),
                     n=np.array(W['n']), scatter=scatter, has_tension=has_tension,
                     meta={**(meta or {}), 'skipped_windows': skipped,
                           'model_tips': model_tips})


def read_recording_dir(path: str | Path, n_modules: int, ambient: float) -> list[Recording]:
    """Every recording of a directory (``recording.yaml`` + MCAP files; or bare MCAP files).

    Raises:
        RecordingError: no directory, no MCAP file, a file without the needed topics, or a
            recording of an arm with another number of modules.
    """
    path = Path(path).expanduser()
    if not path.is_dir():
        raise RecordingError(f'recording directory {path} does not exist')
    info = {}
    if (path / 'recording.yaml').is_file():
        info = yaml.safe_load((path / 'recording.yaml').read_text()) or {}
    files = [path / f for f in info.get('files', [])] or sorted(path.glob('*.mcap'))
    files = [f for f in files if f.is_file()]
    if not files:
        raise RecordingError(f'{path}: no recordings (*.mcap) to fit')
    if int(info.get('n_modules', n_modules)) != n_modules:
        raise RecordingError(f'{path}: recorded on a {info["n_modules"]}-module arm, the arm '
                             f'file has {n_modules} modules (a plan that does not match the arm)')
    return [read_recording_file(f, n_modules, float(info.get('ambient', ambient)),
                                float(info.get('time_scale', 1.0)),
                                meta={k: info.get(k) for k in ('plan', 'arm', 'backend')})
            for f in files]
