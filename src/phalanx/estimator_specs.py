"""The grammar of estimator lists such as ``"ekf,ukf,isam2(robust=tukey,gate_sigma=4)"``.

Pure Python with no imports from the rest of phalanx, so the command line can check an
``--estimators`` argument while parsing it, before anything heavy is loaded::

    specs   := spec ("," spec)*
    spec    := NAME ["(" [option ("," option)*] ")"]
    option  := KEY "=" VALUE          (VALUE: any text without "," "(" ")")
    NAME, KEY := [A-Za-z0-9_]+        (blanks around every token are allowed)
"""

from __future__ import annotations

import re

from phalanx.errors import ConfigError

_WORD = re.compile(r"\s*([A-Za-z0-9_]+)\s*")
_VALUE = re.compile(r"\s*([^,()]*?)\s*(?=[,)]|$)")


def _fail(text: str, pos: int, expected: str) -> ConfigError:
    found = repr(text[pos]) if pos < len(text) else "the end"
    return ConfigError(
        f"--estimators {text!r}: at position {pos + 1}: expected {expected}, found {found}"
    )


def split_estimator_specs(text: str) -> list[tuple[str, str, dict[str, str] | None]]:
    """``(label, name, options-or-None)`` per spec, options as raw text values.

    Raises :class:`ConfigError` naming the first position (1-based) that breaks the grammar,
    and for an empty list.
    """
    if not text.strip():
        raise ConfigError("--estimators: empty list; give at least one estimator name")
    specs = []
    pos = 0
    while True:
        start = pos
        m = _WORD.match(text, pos)
        if m is None:
            blanks = len(text[pos:]) - len(text[pos:].lstrip())
            raise _fail(text, pos + blanks, "an estimator name")
        name, pos = m.group(1), m.end()
        options: dict[str, str] | None = None
        if pos < len(text) and text[pos] == "(":
            options, pos = _options(text, pos + 1)
            pos += len(text[pos:]) - len(text[pos:].lstrip())
        specs.append((text[start:pos].strip(), name, options))
        if pos == len(text):
            return specs
        if text[pos] != ",":
            raise _fail(text, pos, "',' or '(' after the estimator name")
        pos += 1


def _options(text: str, pos: int) -> tuple[dict[str, str], int]:
    """Options from just after ``(`` up to and including ``)``; returns them and the end."""
    options: dict[str, str] = {}
    if text[pos:].lstrip().startswith(")"):
        return options, text.index(")", pos) + 1
    while True:
        m = _WORD.match(text, pos)
        if m is None:
            raise _fail(text, pos, "an option name (key=value) or ')'")
        key, pos = m.group(1), m.end()
        if pos >= len(text) or text[pos] != "=":
            raise _fail(text, pos, f"'=' after option '{key}' (options are key=value)")
        v = _VALUE.match(text, pos + 1)
        if v is None:  # a "(" inside the value
            raise _fail(text, text.index("(", pos + 1), f"a value for '{key}' without '('")
        if not v.group(1):
            raise _fail(text, v.end() if v.end() < len(text) else pos + 1, f"a value for '{key}'")
        options[key] = v.group(1)
        pos = v.end()
        if pos >= len(text):
            raise _fail(text, pos, "')'")
        if text[pos] == ")":
            return options, pos + 1
        pos += 1  # the ","
