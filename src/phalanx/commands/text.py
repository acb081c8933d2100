"""Printed text of the commands: numbers with ``n/a`` where a value is missing."""

from __future__ import annotations

import math
import re


def num(value: float | int | None, spec: str = ".3f", unit: str = "") -> str:
    """A number for printed text, followed by ``unit`` when given: ``n/a`` (no unit: a
    missing value has none) where it is missing (None, NaN, infinite).

    JSON output keeps ``null`` for the same values (:func:`phalanx.io.atomic.write_json`).
    """
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        width = re.match(r"\d*", spec.lstrip("<>^+- ")).group(0)  # type: ignore[union-attr]
        return "n/a".rjust(int(width)) if width else "n/a"
    text = format(value, spec)
    return f"{text} {unit}" if unit else text
