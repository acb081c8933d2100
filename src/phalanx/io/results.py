"""Write one simulation's figures and summary; every file is written atomically."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

from phalanx.simulation.run import SimulationResult, finite_or_none


def atomic_write(path: Path, write: Callable[[IO[bytes]], None]) -> None:
    """Write via a temporary file in the same folder, then rename: never a half file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_summary(result: SimulationResult, path: Path) -> None:
    """``summary.json``: metrics, seed, config hash, version and the resolved scenario."""
    data = {k: finite_or_none(v) for k, v in result.summary().items()}
    data["scenario_config"] = result.scenario.model_dump(mode="json")
    data["estimator_extras"] = result.output.extras
    # extras may hold arrays (a smoother's trajectory): written as lists
    text = json.dumps(data, indent=2, sort_keys=False,
                      default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)).encode()
    atomic_write(path, lambda fh: fh.write(text))


def write_simulation(result: SimulationResult, out_dir: Path, plots: bool = True) -> list[Path]:
    """Write ``summary.json`` and (optionally) ``map.png`` and ``error.png`` to ``out_dir``."""
    out_dir = Path(out_dir)
    written = [out_dir / "summary.json"]
    write_summary(result, written[0])
    if plots:
        from phalanx.plots.figures import simulation_figures

        for name, fig in simulation_figures(result).items():
            path = out_dir / f"{name}.png"
            atomic_write(path, lambda fh, fig=fig: fig.savefig(fh, format="png", dpi=130))
            written.append(path)
    return written
