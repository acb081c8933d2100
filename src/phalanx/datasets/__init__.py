"""Real and exchanged recordings as event streams (:class:`Recording`, :func:`to_stream`).

Loaders: :func:`load_cmu` (CMU ranging-radio ``.mat`` and ``_DR.txt``/``_TD.txt``),
:func:`phalanx.io.pyfg.read_pyfg` (PyFactorGraph/CORA text). :func:`load_recording` picks
by file name. :func:`evaluate_recording` runs an estimator on a recording and scores it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from phalanx.datasets.cmu import dead_reckoning_mismatch_m, load_cmu
from phalanx.datasets.recording import MODES, Recording, to_stream
from phalanx.errors import DataError


def load_recording(path: str | Path, **kwargs: Any) -> Recording:
    """Load ``path`` by its name: ``.mat`` / ``_DR.txt`` / ``_TD.txt`` (CMU) or ``.pyfg``."""
    p = Path(path)
    if p.suffix.lower() == ".pyfg":
        from phalanx.io.pyfg import read_pyfg

        return read_pyfg(p, **kwargs)
    if p.suffix.lower() == ".mat" or p.name.endswith(("_DR.txt", "_TD.txt")):
        return load_cmu(p, **kwargs)
    raise DataError(f"{p}: unknown recording format (expected .mat, NAME_DR.txt, NAME_TD.txt "
                    "or .pyfg)")


def __getattr__(name: str) -> Any:
    if name in ("evaluate_recording", "EvaluationResult"):
        from phalanx.datasets import evaluate

        return getattr(evaluate, name)
    raise AttributeError(name)


__all__ = [
    "MODES",
    "EvaluationResult",
    "Recording",
    "dead_reckoning_mismatch_m",
    "evaluate_recording",
    "load_cmu",
    "load_recording",
    "to_stream",
]
