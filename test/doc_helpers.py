"""Shell commands of the documentation's fenced ``bash`` blocks (``test_readme``, quick-starts)."""
from __future__ import annotations

import re
import shlex
from collections.abc import Iterator

FENCE = re.compile(r'^```(bash|sh|shell)\n(.*?)^```', re.S | re.M)


def shell_commands(text: str) -> Iterator[list[str]]:
    """Each command of every fenced shell block (continuations joined, comments dropped)."""
    for m in FENCE.finditer(text):
        for line in m.group(2).replace('\\\n', ' ').splitlines():
            argv = shlex.split(line, comments=True)
            while argv and re.fullmatch(r'[A-Za-z_][A-Za-z0-9_]*=.*', argv[0]):
                argv.pop(0)                          # VAR=value prefixes
            if argv[:1] == ['nice']:
                argv = argv[3:] if argv[1:2] == ['-n'] else argv[1:]
            if argv and argv[0].startswith('.venv/bin/'):
                argv[0] = argv[0][len('.venv/bin/'):]
            if argv:
                yield argv
