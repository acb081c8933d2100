"""Recording formats, registered like estimators (:mod:`phalanx.estimators`).

A format is a name, the file-name endings it owns, and its loader as ``module:function``
(imported only when a file of that format is loaded, so a format's dependencies load only
when needed). A loader takes the path and keyword options and returns a
:class:`~phalanx.datasets.recording.Recording`. Adding a format is one module with its
loader plus one :func:`register_format` line here (or in a plug-in, at import).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from importlib import import_module
from pathlib import Path
from typing import Any

from phalanx.datasets.recording import Recording
from phalanx.errors import DataError


@dataclass(frozen=True)
class RecordingFormat:
    """One registered format: ``name``, the file-name ``endings`` it owns (matched
    case-insensitively), its ``loader`` (``module:function``) and a one-line description."""

    name: str
    endings: tuple[str, ...]
    loader: str
    description: str

    def matches(self, path: Path) -> bool:
        return path.name.lower().endswith(tuple(e.lower() for e in self.endings))

    def load_function(self) -> Callable[..., Recording]:
        module_name, func = self.loader.split(":")
        fn: Callable[..., Recording] = getattr(import_module(module_name), func)
        return fn


_FORMATS: dict[str, RecordingFormat] = {}


def register_format(name: str, endings: tuple[str, ...], loader: str, description: str) -> None:
    """Register a recording format (a later registration of ``name`` wins)."""
    _FORMATS[name] = RecordingFormat(name, endings, loader, description)


def recording_formats() -> list[RecordingFormat]:
    """The registered formats, by name."""
    return [_FORMATS[k] for k in sorted(_FORMATS)]


def format_of(path: str | Path) -> RecordingFormat:
    """The format owning ``path``'s name; :class:`DataError` naming the known endings."""
    p = Path(path)
    for fmt in recording_formats():
        if fmt.matches(p):
            return fmt
    known = ", ".join(e for f in recording_formats() for e in f.endings)
    raise DataError(f"{p}: unknown recording format (expected a name ending in {known})")


def load_recording(path: str | Path, **kwargs: Any) -> Recording:
    """Load ``path`` with the loader of its format (by file name)."""
    return format_of(path).load_function()(Path(path), **kwargs)


register_format("cmu", (".mat", "_DR.txt", "_TD.txt"), "phalanx.datasets.cmu:load_cmu",
                "CMU ranging-radio recordings (MATLAB .mat, or the _DR.txt/_TD.txt pair)")
register_format("pyfg", (".pyfg",), "phalanx.io.pyfg:read_pyfg",
                "PyFactorGraph / CORA plain-text factor graphs")
