"""Points on the command line as people type them: one helper for every CLI that takes one.

Every goal of the shipped goal regions has x < 0, and argparse reads a value that starts with a
minus sign and is not a plain number (``-45,5,55``) as an unknown option. :class:`PointParser`
(an ``argparse.ArgumentParser``) accepts all of these for an option added with
:meth:`PointParser.add_point` (one point) or :meth:`PointParser.add_points` (a list)::

    --goal -45,5,55        --goal=-45,5,55        --goal -45 5 55       --goal "-45, 5, 55"
    --goals "-45,5,55;-50,0,50"    --goals=-45,5,55;-50,0,50    --goals -45,5,55 -50,0,50

Numbers are separated by commas and/or spaces, points by ``;`` (or given as separate words).
Before argparse sees the command line, the words after such an option that look like numbers
or number lists are joined into ``--option=<text>``, so a negative first number is never taken
for an option. Parsing (:func:`parse_point`, :func:`parse_points`) gives (3,) float arrays and a
``ValueError`` naming the bad entry; argparse turns that into its usual usage error (exit 2).

Pure Python and numpy: importing it costs nothing (``--help`` stays fast).
"""
from __future__ import annotations

import argparse
import re
from collections.abc import Callable

import numpy as np

__all__ = ['PointParser', 'parse_point', 'parse_points', 'POINT_HELP', 'POINTS_HELP']

POINT_HELP = 'x,y,z in mm (e.g. --goal -45,5,55 or --goal -45 5 55)'
POINTS_HELP = 'goals in mm, "x,y,z;x,y,z" (e.g. --goals "-45,5,55;-50,0,50")'

# a word made only of numbers and separators: "-45,5,55", "-45", "1e-3,2;3", "-45, 5, 55"
_NUMERIC_WORD = re.compile(r'^[\s,;]*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?'
                           r'([\s,;]+[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?)*[\s,;]*$')


def parse_point(text: str, name: str = '--goal') -> np.ndarray:
    """``'x,y,z'`` / ``'x y z'`` (mm) -> (3,) float array.

    Raises:
        ValueError: not exactly three finite numbers (the message names ``name`` and the text).
    """
    parts = [s for s in re.split(r'[\s,]+', str(text).strip()) if s]
    try:
        g = np.array([float(s) for s in parts], dtype=np.float64)
    except ValueError:
        g = np.zeros(0)
    if g.shape != (3,):
        raise ValueError(f'{name} must be three numbers x,y,z in mm, got {text!r}')
    if not np.all(np.isfinite(g)):
        raise ValueError(f'{name} must be finite numbers, got {text!r}')
    return g


def parse_points(text: str, name: str = '--goals') -> list[np.ndarray]:
    """``'x,y,z;x,y,z'`` (mm) -> list of (3,) arrays; ``ValueError`` naming the bad entry."""
    entries = [p for p in str(text).split(';') if p.strip()]
    if not entries:
        raise ValueError(f'{name} is empty; give "x,y,z;x,y,z" in mm')
    out = []
    for i, part in enumerate(entries):
        try:
            out.append(parse_point(part, name))
        except ValueError:
            raise ValueError(f'{name} entry {i + 1} ({part.strip()!r}) is not three finite '
                             f'numbers x,y,z in mm') from None
    return out


class PointParser(argparse.ArgumentParser):
    """``ArgumentParser`` that also accepts points with a leading minus (module docstring)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)
        self._point_options: dict[str, bool] = {}     # option string -> a list of points

    def add_point(self, *flags: str, **kwargs: object) -> argparse.Action:
        """An option taking one point (value: a (3,) array in mm)."""
        return self._add_point_option(flags, False, POINT_HELP, 'X,Y,Z', kwargs)

    def add_points(self, *flags: str, **kwargs: object) -> argparse.Action:
        """An option taking one or more points (value: a list of (3,) arrays in mm)."""
        return self._add_point_option(flags, True, POINTS_HELP, '"X,Y,Z;X,Y,Z"', kwargs)

    def _add_point_option(self, flags: tuple, many: bool, help_text: str, metavar: str,
                          kwargs: dict) -> argparse.Action:
        kwargs.setdefault('help', help_text)
        kwargs.setdefault('metavar', metavar)
        for f in flags:
            self._point_options[f] = many
        parse = parse_points if many else parse_point
        return self.add_argument(*flags, type=_typed(parse, flags[0]), **kwargs)

    def parse_known_args(self, args: list[str] | None = None,
                         namespace: argparse.Namespace | None = None
                         ) -> tuple[argparse.Namespace, list[str]]:
        """As argparse's, on the command line with point options joined (module docstring)."""
        import sys  # noqa: PLC0415
        argv = list(sys.argv[1:] if args is None else args)
        return super().parse_known_args(self.join_points(argv), namespace)

    def join_points(self, argv: list[str]) -> list[str]:
        """``argv`` with ``--goal -45 5 55`` and the like rewritten as ``--goal=-45,5,55``."""
        out: list[str] = []
        i = 0
        while i < len(argv):
            word = argv[i]
            if word == '--':
                out.extend(argv[i:])
                break
            many = self._point_options.get(word)
            if many is None:
                out.append(word)
                i += 1
                continue
            vals = []
            j = i + 1
            while j < len(argv) and _NUMERIC_WORD.match(argv[j]):
                vals.append(argv[j].strip())
                j += 1
                if not many and len(re.split(r'[\s,]+', ' '.join(vals).strip(' ,'))) >= 3:
                    break
            if not vals:            # no value, or one that is not numeric: argparse says why
                out.append(word)
                i += 1
                continue
            if many and not any(';' in v for v in vals) and len(vals) > 1 and all(
                    len([s for s in re.split(r'[\s,]+', v) if s]) == 3 for v in vals):
                text = ';'.join(vals)       # --goals -45,5,55 -50,0,50
            else:
                text = ','.join(v.strip(' ,') for v in vals) if not many else ' '.join(vals)
            out.append(f'{word}={text}')
            i = j
        return out


def _typed(fn: Callable, name: str) -> Callable:
    def conv(text: str) -> object:
        try:
            return fn(text, name)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    conv.__name__ = 'point'
    return conv
