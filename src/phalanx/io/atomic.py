"""Atomic file writes: a reader (or a resumed run) never sees a half-written file.

Write to a temporary file in the same folder, flush and fsync it, rename it over the target,
then fsync the folder so the rename itself survives a power loss. The file gets the mode a
plain ``open()`` would give it (0666 less the umask), not the 0600 of a temporary file, so
shared results stay readable. A path that cannot be written (a file where a folder should
be, no permission) is a :class:`~phalanx.errors.DataError` naming it.
"""

from __future__ import annotations

import functools
import json
import math
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from phalanx.errors import DataError

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure


@functools.cache
def file_mode() -> int:
    """0666 less the process umask: the mode ``open(path, "w")`` gives a new file."""
    try:  # Linux: read it without changing it
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except OSError:  # pragma: no cover - no procfs
        pass
    umask = os.umask(0o022)  # pragma: no cover
    os.umask(umask)  # pragma: no cover
    return 0o666 & ~umask  # pragma: no cover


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
    if path.is_dir():
        raise DataError(f"{path}: is a folder; cannot write a file there")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".tmp-{path.name}-")
    except (FileExistsError, NotADirectoryError):
        raise DataError(f"{path}: cannot write: a file is in the way of its folder") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot write: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fchmod(fh.fileno(), file_mode())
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


def _nulls_for_missing(value: Any) -> Any:
    """NaN and infinities (missing values) as None: JSON has no NaN, readers expect null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _nulls_for_missing(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_nulls_for_missing(v) for v in value]
    if hasattr(value, "tolist"):  # NumPy scalars and arrays
        return _nulls_for_missing(value.tolist())
    return value


def write_json(path: Path, data: Any) -> None:
    """Indented JSON, atomically; missing values (NaN) become null, arrays lists, other
    unknown values text."""
    text = json.dumps(_nulls_for_missing(data), indent=2, default=_to_json, allow_nan=False)
    atomic_write_bytes(path, (text + "\n").encode())


def write_figures(
    out_dir: Path,
    figures: Mapping[str, Figure],
    dpi: int = 130,
    formats: tuple[str, ...] = ("png",),
) -> list[Path]:
    """Each figure as ``out_dir/NAME.<format>``, atomically; returns the paths."""
    written = []
    for name, fig in figures.items():
        for fmt in formats:
            path = Path(out_dir) / f"{name}.{fmt}"
            atomic_write(path, lambda fh, fig=fig, fmt=fmt: fig.savefig(fh, format=fmt, dpi=dpi))
            written.append(path)
    return written
