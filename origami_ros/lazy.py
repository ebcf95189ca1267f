"""Names of a package imported on first use (PEP 562), for ``model/`` and ``design/``.

A package whose modules are slow to import (numba kernels, the planner) lists its public names
and the module of each; a tool that needs only a light one (``ModelParams``) does not load the
rest.
"""
from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

__all__ = ['lazy_exports']


def lazy_exports(package: str, names: dict[str, str],
                 namespace: dict[str, Any]) -> tuple[Callable[[str], Any], Callable[[], list]]:
    """The package's ``__getattr__`` and ``__dir__`` for ``names`` (name -> its module).

    Args:
        package: the package's ``__name__``.
        names: each public name and the module (relative to the package) that defines it.
        namespace: the package's ``globals()`` (a name, once imported, is cached there).
    """
    def __getattr__(name: str) -> Any:
        mod = names.get(name)
        if mod is None:
            raise AttributeError(f'module {package!r} has no attribute {name!r}')
        value = getattr(importlib.import_module(f'{package}.{mod}'), name)
        namespace[name] = value
        return value

    def __dir__() -> list:
        return sorted(set(namespace) | set(names))

    return __getattr__, __dir__
