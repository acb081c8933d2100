"""Start-up time of the ``phalanx`` command (``--help``, ``--version``, ``scenarios``,
``estimators``) against a reference source tree (e.g. a checkout from before the lazy
imports), interleaved in the same run so both see the same machine load.

Reports, per command and tree, the median and range over ``--repeat`` runs of the wall time
and of the CPU time (user + system of the child: the wall time of an idle machine, and
much less sensitive to other work on a shared one), the same for a bare ``python -c pass``
(the interpreter's own start, site packages included), and the load average before and
after. Also prints what ``python -X importtime`` attributes to ``import phalanx``.

    python benchmarks/bench_startup.py --reference /path/to/old/src [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

COMMANDS = (["--help"], ["--version"], ["scenarios"], ["estimators"])
SRC = Path(__file__).resolve().parents[1] / "src"


def timed(argv: list[str], src: Path | None) -> tuple[float, float]:
    """Wall and CPU seconds of one child process."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = str(src)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   check=False)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def import_phalanx_us(src: Path) -> int:
    """Cumulative microseconds ``-X importtime`` gives ``import phalanx``."""
    out = subprocess.run([sys.executable, "-X", "importtime", "-c", "import phalanx"],
                         env={**os.environ, "PYTHONPATH": str(src)}, capture_output=True,
                         text=True, check=False).stderr
    line = next(line for line in out.splitlines() if re.search(r"\|\s*phalanx$", line))
    return int(line.split("|")[1])


def summary(values: list[float]) -> str:
    return f"{statistics.median(values):5.2f} s ({min(values):.2f}-{max(values):.2f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reference", type=Path, required=True,
                        help="src folder of the reference tree")
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    trees = {"reference": args.reference, "this tree": SRC}
    results: dict[tuple[str, str], list[tuple[float, float]]] = {}
    load_before = os.getloadavg()[0]
    for _ in range(args.repeat):
        for label, src in trees.items():
            for command in COMMANDS:
                key = (label, " ".join(command))
                results.setdefault(key, []).append(
                    timed([sys.executable, "-m", "phalanx.cli", *command], src))
        results.setdefault(("python", "-c pass"), []).append(
            timed([sys.executable, "-c", "pass"], None))
    print(f"load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after; "
          f"{os.cpu_count()} cores; Python {sys.version.split()[0]}; {args.repeat} runs each")
    print(f"{'tree':10s} {'command':12s} {'wall median (range)':>24s} "
          f"{'CPU median (range)':>24s}")
    for (label, command), runs in results.items():
        print(f"{label:10s} {command:12s} {summary([w for w, _ in runs]):>24s} "
              f"{summary([c for _, c in runs]):>24s}")
    for label, src in trees.items():
        print(f"import phalanx ({label}): {import_phalanx_us(src) / 1000:.1f} ms (-X importtime)")


if __name__ == "__main__":
    main()
