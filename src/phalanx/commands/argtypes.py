"""Argument types of the command line: a bad value is refused while parsing, in one line
naming the option (``phalanx compare: error: argument --workers: ...``), before any work.

Light on purpose (no NumPy): parsing must not slow ``phalanx --help`` down.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
from collections.abc import Callable
from pathlib import Path

from phalanx.errors import PhalanxError

MAX_SEED = 2**63 - 1
"""Seeds are SeedSequence entropy; studies store them as signed 64-bit integers."""


def _integer(text: str) -> int:
    try:
        return int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None


def seed(text: str) -> int:
    """A seed: a whole number 0 .. 2**63-1."""
    value = _integer(text)
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"a seed is a whole number >= 0 (and < 2**63), got {text}")
    return value


def at_least(low: int, high: int | None = None) -> Callable[[str], int]:
    """A whole number >= ``low`` (and <= ``high``)."""

    def parse(text: str) -> int:
        value = _integer(text)
        if value < low:
            raise argparse.ArgumentTypeError(f"needs a whole number >= {low}, got {text}")
        if high is not None and value > high:
            raise argparse.ArgumentTypeError(f"is at most {high}, got {text}")
        return value

    parse.__name__ = f"int>={low}"
    return parse


def non_negative_float(text: str) -> float:
    """A finite number >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return value


def name(text: str) -> str:
    """A non-empty name (an estimator, a scenario)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a name, got an empty string")
    return text.strip()


def estimator_list(text: str) -> str:
    """A comma-separated estimator list; its grammar is checked here, names later."""
    from phalanx.estimator_specs import split_estimator_specs

    try:
        split_estimator_specs(text)
    except PhalanxError as exc:
        raise argparse.ArgumentTypeError(
            str(exc).removeprefix("--estimators").lstrip(": ")
        ) from None
    return text


_ADDRESS = re.compile(r"(?:(?P<proto>[a-z][a-z0-9+.-]*)://)?(?P<host>\[[0-9a-fA-F:.]+\]|"
                      r"[A-Za-z0-9_.-]+):(?P<port>[0-9]{1,5})")


def scheduler_address(text: str) -> str:
    """A Dask scheduler address ``[tcp|tls|ws|wss|inproc|ucx://]HOST:PORT``."""
    m = _ADDRESS.fullmatch(text.strip())
    protocols = {None, "tcp", "tls", "ws", "wss", "ucx", "inproc"}
    if m is None or m.group("proto") not in protocols or not 0 < int(m.group("port")) < 65536:
        raise argparse.ArgumentTypeError(
            f"expected a scheduler address like tcp://HOST:8786, got {text!r}"
        )
    return text.strip()


def _nearest_existing(path: Path) -> Path:
    probe = path.absolute()
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return probe


def _writable(folder: Path, label: str) -> None:
    """Refuse a folder that cannot be made or written: a file on its way, or no access."""
    probe = _nearest_existing(folder)
    if not probe.is_dir():
        raise argparse.ArgumentTypeError(f"{label}: {probe} is a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"{label}: no permission to write in {probe}")


def out_folder(text: str) -> Path:
    """An output folder: absent (made later) or a folder, never an existing file."""
    path = Path(text)
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder, got an empty string")
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} exists and is not a folder")
    _writable(path, str(path))
    return path


def out_file(text: str) -> Path:
    """An output file: absent or a file (replaced), never a folder."""
    path = Path(text)
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a file name, got an empty string")
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a folder; give a file name, e.g. run.pyfg")
    _writable(path.parent, str(path))
    return path


def existing_folder(text: str) -> Path:
    """A folder that exists."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{path}: no such folder")
    if not path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a file, not a folder")
    return path



def key_value(text: str) -> tuple[str, object]:
    """An estimator option ``KEY=VALUE``: the value read as JSON (``1.5``, ``true``,
    ``[1, 2]``), else kept as the text (``node_height=state``)."""
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key.strip(), json.loads(value)
    except json.JSONDecodeError:
        return key.strip(), value
