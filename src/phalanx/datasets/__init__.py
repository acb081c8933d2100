"""Real and exchanged recordings as event streams (:class:`Recording`, :func:`to_stream`).

Loaders: :func:`load_cmu` (CMU ranging-radio ``.mat`` and ``_DR.txt``/``_TD.txt``),
:func:`phalanx.io.pyfg.read_pyfg` (PyFactorGraph/CORA text), registered in
:mod:`phalanx.datasets.formats`; :func:`load_recording` picks by file name.
:func:`evaluate_recording` runs an estimator on a recording and scores it.
"""

from __future__ import annotations

from typing import Any

from phalanx.datasets.cmu import dead_reckoning_mismatch_m, load_cmu
from phalanx.datasets.formats import load_recording, recording_formats, register_format
from phalanx.datasets.recording import MODES, Recording, to_stream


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
    "recording_formats",
    "register_format",
    "to_stream",
]
