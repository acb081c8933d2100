"""Atomic file writes: a reader (or a resumed run) never sees a half-written file.

Write to a temporary file in the same folder, flush and fsync it, rename it over the target,
then fsync the folder so the rename itself survives a power loss.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, Any

from matplotlib.figure import Figure


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def atomic_write(path: Path, write: Callable[[IO[bytes]], Any]) -> None:
    """Call ``write(fh)`` on a temporary file, then rename it to ``path`` (folders made)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".tmp-{path.name}-")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    atomic_write(path, lambda fh: fh.write(data))


def _to_json(value: Any) -> Any:
    # arrays (a smoother's trajectory in the extras) as lists, anything else as text
    return value.tolist() if hasattr(value, "tolist") else str(value)


def write_json(path: Path, data: Any) -> None:
    """Indented JSON, atomically; arrays become lists, other unknown values text."""
    atomic_write_bytes(path, (json.dumps(data, indent=2, default=_to_json) + "\n").encode())


def write_figures(out_dir: Path, figures: Mapping[str, Figure], dpi: int = 130) -> list[Path]:
    """Each figure as ``out_dir/NAME.png``, atomically; returns the paths."""
    written = []
    for name, fig in figures.items():
        path = Path(out_dir) / f"{name}.png"
        atomic_write(path, lambda fh, fig=fig: fig.savefig(fh, format="png", dpi=dpi))
        written.append(path)
    return written
