"""Writing files atomically: never half a file on disk (no rclpy, no numba).

Every writer here writes to a temporary file next to the target, flushes and fsyncs it, gives
it the usual mode (the umask's) and renames it into place (``os.replace``): a reader sees the
old file or the new one, and an interrupted write leaves no partial file behind.
"""
from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

__all__ = ['write_atomic', 'write_text', 'write_json', 'save_figure']


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomic(path: str | Path, write: Callable[[IO], Any], mode: str = 'wb') -> None:
    """Call ``write(fileobj)`` on a temporary file next to ``path``, then rename it into place.

    Args:
        path: the target file (its folder is created if missing).
        write: writes the content to the open file object.
        mode: ``'wb'`` (bytes) or ``'w'`` (text).
    """
    d = os.path.dirname(os.path.abspath(path))
    os.makedirs(d, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=d, prefix='.' + os.path.basename(path) + '.', suffix='.tmp')
    try:
        with os.fdopen(fd, mode) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())   # mkstemp creates 0600; give the usual mode
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically."""
    write_atomic(path, lambda f: f.write(text), mode='w')


def write_json(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    write_text(path, json.dumps(obj, indent=2))


def save_figure(fig: Any, path: str | Path, **savefig_kwargs: Any) -> None:
    """Save a matplotlib figure to ``path`` atomically (its format from the suffix)."""
    fmt = Path(path).suffix.lstrip('.') or 'png'
    write_atomic(path, lambda f: fig.savefig(f, format=fmt, **savefig_kwargs))
