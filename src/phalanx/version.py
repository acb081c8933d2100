"""The installed package version, looked up without importing the rest of phalanx."""

from __future__ import annotations

import functools


@functools.lru_cache(maxsize=1)
def package_version() -> str:
    """Installed phalanx version (``0+unknown`` from a bare source tree); looked up once
    (the metadata lookup costs about 1.5 ms, a few percent of a Monte Carlo run)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("phalanx")
    except PackageNotFoundError:  # pragma: no cover
        return "0+unknown"
