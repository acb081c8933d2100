"""Write one simulation's figures and summary; every file is written atomically."""

from __future__ import annotations

from pathlib import Path

from phalanx._meta import finite_or_none
from phalanx.io.atomic import write_figures, write_json
from phalanx.simulation.run import SimulationResult


def write_summary(result: SimulationResult, path: Path) -> None:
    """``summary.json``: metrics, seed, config hash, version and the resolved scenario."""
    data = {k: finite_or_none(v) for k, v in result.summary().items()}
    data["scenario_config"] = result.scenario.model_dump(mode="json")
    data["estimator_extras"] = result.output.extras
    write_json(path, data)


def write_simulation(result: SimulationResult, out_dir: Path, plots: bool = True) -> list[Path]:
    """Write ``summary.json`` and (optionally) ``map.png`` and ``error.png`` to ``out_dir``."""
    out_dir = Path(out_dir)
    written = [out_dir / "summary.json"]
    write_summary(result, written[0])
    if plots:
        from phalanx.plots.figures import simulation_figures

        written += write_figures(out_dir, simulation_figures(result))
    return written
