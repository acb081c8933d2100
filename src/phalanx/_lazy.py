"""Module ``__getattr__`` for packages whose names load heavy dependencies on first use.

``import phalanx`` and the ``phalanx`` command must not pay for NumPy, SciPy, numba,
Pydantic or Matplotlib until something needs them (``phalanx --help`` starts in about
0.1 s instead of 1 s; docs/benchmarks.md).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from importlib import import_module
from typing import Any


def lazy_getattr(package: str, homes: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` importing ``homes[name]`` (a module path) on first access."""

    def __getattr__(name: str) -> Any:
        home = homes.get(name)
        if home is None:
            raise AttributeError(f"module '{package}' has no attribute '{name}'")
        return getattr(import_module(home), name)

    return __getattr__
