"""Shared bits of the benchmark scripts: machine description and the JSON report."""
from __future__ import annotations

import json
import platform
from pathlib import Path


def cpu_model() -> str:
    try:
        for line in open('/proc/cpuinfo'):
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def write_report(res: dict, out: str | Path) -> Path:
    """Write the benchmark's results as JSON (parents created) and say where."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f'wrote {out}')
    return out
