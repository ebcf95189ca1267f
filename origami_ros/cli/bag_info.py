"""``origami-bag-info``: ``ros2 bag info`` for machines without the ``ros2`` command.

    origami-bag-info episode.mcap                 # like ros2 bag info
    origami-bag-info episode.mcap --json          # machine-readable
    origami-bag-info episode.mcap.partial --recover   # rebuild an interrupted recording first

Reads the file with the independent ``rosbags`` library (the MCAP summary), so what it prints is
what any other reader sees: size, storage, duration, start and end, message count, and per topic
its type, count, serialization format and offered QoS. A directory (a rosbag2 bag with
``metadata.yaml``) works too. Exit status 0, 1 if the file cannot be read, 2 on usage errors.
"""
from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime
from pathlib import Path

from rosbags.rosbag2 import Reader


def _size(n: int) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if n < 1024 or unit == 'GiB':
            return f'{n:.1f} {unit}' if unit != 'B' else f'{n} B'
        n /= 1024.0
    return f'{n} B'  # pragma: no cover


def _when(ns: int) -> str:
    t = datetime.fromtimestamp(ns / 1e9)
    return (f'{t.strftime("%b %d %Y %H:%M:%S")}.{(ns // 1_000_000) % 1000:03d} '
            f'({ns // 1_000_000_000}.{ns % 1_000_000_000:09d})')


def bag_info(path: str | Path) -> dict:
    """Summary of a bag (a ``.mcap`` file or a rosbag2 directory) read with ``rosbags``."""
    path = Path(path)
    with Reader(path) as r:
        topics = []
        for c in sorted(r.connections, key=lambda c: c.topic):
            qos = []
            ext = getattr(c, 'ext', None)
            for q in (getattr(ext, 'offered_qos_profiles', None) or []):
                try:
                    qos.append({'history': q.history.name.lower(), 'depth': q.depth,
                                'reliability': q.reliability.name.lower(),
                                'durability': q.durability.name.lower()})
                except AttributeError:  # pragma: no cover - older rosbags
                    pass
            topics.append({'topic': c.topic, 'type': c.msgtype, 'count': int(c.msgcount),
                           'serialization_format': getattr(ext, 'serialization_format', 'cdr'),
                           'qos': qos})
        start, end = int(r.start_time), int(r.end_time)
        count = int(r.message_count)
        files = [str(p) for p in getattr(r, 'paths', [path])]
    size = path.stat().st_size if path.is_file() else sum(
        p.stat().st_size for p in path.rglob('*') if p.is_file())
    if count == 0:
        start = end = 0
    return {'files': files, 'size_bytes': size, 'storage_id': 'mcap' if str(path).endswith(
        '.mcap') or path.is_dir() else 'unknown', 'duration_s': max(0, end - start) * 1e-9,
        'start_ns': start, 'end_ns': end, 'messages': count, 'topics': topics}


def format_info(info: dict) -> str:
    """The text ``ros2 bag info`` prints, of :func:`bag_info`'s summary."""
    w = 19
    lines = [f'{"Files:":<{w}}{", ".join(Path(f).name for f in info["files"])}',
             f'{"Bag size:":<{w}}{_size(info["size_bytes"])}',
             f'{"Storage id:":<{w}}{info["storage_id"]}',
             f'{"Duration:":<{w}}{info["duration_s"]:.9f}s']
    if info['messages']:
        lines += [f'{"Start:":<{w}}{_when(info["start_ns"])}',
                  f'{"End:":<{w}}{_when(info["end_ns"])}']
    lines.append(f'{"Messages:":<{w}}{info["messages"]}')
    tl = max([len(t['topic']) for t in info['topics']] + [1])
    yl = max([len(t['type']) for t in info['topics']] + [1])
    first = True
    for t in info['topics']:
        head = 'Topic information:' if first else ''
        q = t['qos'][0] if t['qos'] else None
        qs = f' | QoS: {q["reliability"]}, {q["durability"]}, depth {q["depth"]}' if q else ''
        lines.append(f'{head:<{w}}Topic: {t["topic"]:<{tl}} | Type: {t["type"]:<{yl}} | '
                     f'Count: {t["count"]} | Serialization Format: {t["serialization_format"]}'
                     f'{qs}')
        first = False
    if first:
        lines.append(f'{"Topic information:":<{w}}(none)')
    return '\n'.join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the command (console script ``origami-bag-info``); returns the exit status."""
    ap = argparse.ArgumentParser(prog='origami-bag-info', description=__doc__.split('\n')[0])
    ap.add_argument('bag', help='an .mcap file (or a rosbag2 directory)')
    ap.add_argument('--json', action='store_true', help='print JSON instead of text')
    ap.add_argument('--recover', action='store_true',
                    help='for an interrupted *.mcap.partial: rebuild a finished file from its '
                         'complete chunks first (written next to it) and describe that')
    args = ap.parse_args(argv)
    path = Path(args.bag)
    if not path.exists():
        print(f'origami-bag-info: {path} does not exist', file=sys.stderr)
        return 2
    if args.recover or path.name.endswith('.partial'):
        if not args.recover:
            print(f'origami-bag-info: {path} is an unfinished recording; use --recover',
                  file=sys.stderr)
            return 1
        from origami_ros.recording import recover  # noqa: PLC0415 - lazy: 1 s, --recover only
        out, kept = recover(path)
        print(f'recovered {kept} messages into {out}', file=sys.stderr)
        path = out
    try:
        info = bag_info(path)
    except Exception as e:  # rosbags raises its own error types
        print(f'origami-bag-info: cannot read {path}: {type(e).__name__}: {e}', file=sys.stderr)
        return 1
    try:
        print(json.dumps(info, indent=2) if args.json else format_info(info), flush=True)
    except BrokenPipeError:  # e.g. piped into head
        pass
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
