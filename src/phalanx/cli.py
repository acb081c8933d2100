"""The ``phalanx`` command: a thin layer over the library.

Each sub-command lives in its own module listed in ``_COMMAND_MODULES``; a module provides
``register(subparsers)`` which adds its parser(s) and sets ``func`` to a callable taking the
parsed arguments and returning an exit code. Heavy imports stay inside those callables so
``phalanx --help`` is instant. :class:`~phalanx.errors.PhalanxError` becomes a one-paragraph
message on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from importlib import import_module
from typing import NoReturn

from phalanx.errors import PhalanxError

_COMMAND_MODULES = [
    "phalanx.commands.simulate",
    "phalanx.commands.experiment",
    "phalanx.commands.data",
    "phalanx.commands.estimators",
    "phalanx.commands.plan",
]


def printable(text: str, keep_newlines: bool = False) -> str:
    """``text`` with control characters escaped (``\\r``, ``\\x1b``), so that an argument
    or a file's content echoed in an error cannot split or rewrite the error line."""
    return "".join(c if c.isprintable() or (keep_newlines and c == "\n")
                   else c.encode("unicode_escape").decode("ascii") for c in text)


class OneLineParser(argparse.ArgumentParser):
    """Argument errors as one line, ``phalanx CMD: error: ...``, exit code 2; no usage
    block (``phalanx CMD --help`` shows it). Sub-command parsers are of this class too."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {printable(message)} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="phalanx",
        description=(
            "Range-only wireless-sensor-network SLAM for planetary rovers: simulate drives "
            "with launched UWB nodes, run estimators, run Monte Carlo studies."
        ),
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMAND_MODULES:
        import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    if args.version:
        from phalanx.version import package_version

        print(package_version())
        return 0
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except PhalanxError as exc:
        print(f"phalanx: error: {printable(str(exc), keep_newlines=True)}", file=sys.stderr)
        return 2
    except OSError as exc:  # the environment, not the input: a full disk, a vanished folder
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"phalanx: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("phalanx: interrupted; finished work is kept", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
