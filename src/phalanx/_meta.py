"""Version, hashing, seeding and JSON helpers every layer may use (imports nothing of phalanx
but :mod:`phalanx.types`)."""

from __future__ import annotations

import hashlib
import math
from typing import Protocol

import numpy as np

from phalanx.version import package_version

__all__ = ["SeedLike", "config_hash", "finite_or_none", "make_rng", "package_version"]

SeedLike = int | np.random.SeedSequence | np.random.Generator


class _JsonDumpable(Protocol):
    def model_dump_json(self) -> str: ...


def config_hash(config: _JsonDumpable) -> str:
    """SHA-256 (first 16 hex digits) of a resolved configuration (a pydantic model, defaults
    included)."""
    return hashlib.sha256(config.model_dump_json().encode()).hexdigest()[:16]


def make_rng(seed: SeedLike) -> np.random.Generator:
    """The run's one generator from an int, a SeedSequence, or a Generator (used as is)."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


def finite_or_none(value: float) -> float | None:
    """JSON-friendly: NaN becomes None."""
    return None if isinstance(value, float) and math.isnan(value) else value
