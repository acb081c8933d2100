"""Monte Carlo studies: definitions (:mod:`.study`), runner, storage and report.

The contract for scenario generators and findings is documented in
:mod:`phalanx.experiments.study`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from phalanx._lazy import lazy_getattr

if TYPE_CHECKING:  # pragma: no cover
    from phalanx.experiments.study import (
        FINDINGS,
        GENERATORS,
        Configuration,
        FigureSpec,
        Finding,
        Study,
        builtin_study_names,
        load_study,
        register_findings,
        register_generator,
    )

__all__ = [
    "FINDINGS",
    "GENERATORS",
    "Configuration",
    "FigureSpec",
    "Finding",
    "Study",
    "builtin_study_names",
    "load_study",
    "register_findings",
    "register_generator",
]

__getattr__ = lazy_getattr(__name__, dict.fromkeys(__all__, "phalanx.experiments.study"))
