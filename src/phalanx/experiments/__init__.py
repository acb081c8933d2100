"""Monte Carlo studies: definitions (:mod:`.study`), runner, storage and report.

The contract for scenario generators and findings is documented in
:mod:`phalanx.experiments.study`.
"""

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
