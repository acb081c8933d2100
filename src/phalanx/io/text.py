"""Reading a user's text file: every way it can fail is one clean error naming the file."""

from __future__ import annotations

from pathlib import Path

from phalanx.errors import ConfigError, PhalanxError

MAX_TEXT_BYTES = 256 * 1024**2
"""Largest text file read whole (scenario, study, pyfg or CMU text recording)."""


def read_text_file(
    path: Path,
    what: str = "file",
    error: type[PhalanxError] = ConfigError,
    max_bytes: int = MAX_TEXT_BYTES,
) -> str:
    """The UTF-8 text of ``path``; ``error`` naming it when it is missing, a folder,
    unreadable, larger than ``max_bytes``, binary (NUL bytes) or not UTF-8."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            data = fh.read(max_bytes + 1)
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except IsADirectoryError:
        raise error(f"{path}: is a folder, expected a {what}") from None
    except PermissionError:
        raise error(f"{path}: permission denied (cannot read the {what})") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror or exc}") from None
    if len(data) > max_bytes:
        raise error(f"{path}: larger than {max_bytes // 1024**2} MiB; not a {what}")
    if b"\0" in data:
        raise error(f"{path}: binary data (NUL bytes); expected a text {what}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte {exc.start}); expected a {what}") from None
