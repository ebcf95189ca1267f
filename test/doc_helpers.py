"""Commands of the documentation's code (``test_readme``, ``test_first_tries``, quick-starts).

One parser: :func:`shell_commands` reads the fenced ``bash`` blocks (every one of their commands
must run), :func:`code_commands` every code line (any fenced block, and 4-space indented lines);
both join continued lines, drop comments, ``VAR=value`` prefixes, ``nice`` and ``.venv/bin/``.
"""
from __future__ import annotations

import re
import shlex
from collections.abc import Iterator

FENCE = re.compile(r'^```(bash|sh|shell)\n(.*?)^```', re.S | re.M)


def _argv(line: str) -> list[str]:
    """A command line as its words, normalised (module docstring)."""
    argv = shlex.split(line, comments=True)
    while argv and re.fullmatch(r'[A-Za-z_][A-Za-z0-9_]*=.*', argv[0]):
        argv.pop(0)                          # VAR=value prefixes
    if argv[:1] == ['nice']:
        argv = argv[3:] if argv[1:2] == ['-n'] else argv[1:]
    if argv and argv[0].startswith('.venv/bin/'):
        argv[0] = argv[0][len('.venv/bin/'):]
    return argv


def shell_commands(text: str) -> Iterator[list[str]]:
    """Each command of every fenced shell block (continuations joined, comments dropped)."""
    for m in FENCE.finditer(text):
        for line in m.group(2).replace('\\\n', ' ').splitlines():
            argv = _argv(line)
            if argv:
                yield argv


def code_commands(text: str, programs: tuple[str, ...]) -> Iterator[list[str]]:
    """Each line of code (in any fenced block, or indented 4 spaces) that runs one of ``programs``.

    A line that does not split as a command (a table, prose with a quote) is passed over.
    """
    inside = False
    for line in text.replace('\\\n', ' ').splitlines():
        if line.startswith('```'):
            inside = not inside
            continue
        if (inside or line.startswith('    ')) and line.strip().startswith(programs):
            try:
                argv = _argv(line.strip())
            except ValueError:
                continue
            if argv and argv[0] in programs:
                yield argv
