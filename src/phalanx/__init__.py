"""phalanx: range-only wireless-sensor-network SLAM for planetary rovers.

Library entry points::

    import phalanx
    scenario = phalanx.load_scenario("default")      # or a path to a TOML file
    result = phalanx.simulate(scenario, seed=7)
    result.metrics.rover_rmse_m, result.metrics.node_rmse_m

The entry points are imported on first use (module ``__getattr__``), so that ``import
phalanx`` and the ``phalanx`` command start without loading NumPy, SciPy or numba.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from phalanx._lazy import lazy_getattr
from phalanx.errors import ConfigError, DataError, PhalanxError

if TYPE_CHECKING:  # pragma: no cover
    from phalanx.scenario import (
        Scenario,
        builtin_scenario_names,
        default_scenario,
        load_scenario,
    )
    from phalanx.simulation.run import SimulationResult, simulate

__getattr__ = lazy_getattr(__name__, {
    "Scenario": "phalanx.scenario",
    "builtin_scenario_names": "phalanx.scenario",
    "default_scenario": "phalanx.scenario",
    "load_scenario": "phalanx.scenario",
    "SimulationResult": "phalanx.simulation.run",
    "simulate": "phalanx.simulation.run",
})


__all__ = [
    "ConfigError",
    "DataError",
    "PhalanxError",
    "Scenario",
    "SimulationResult",
    "builtin_scenario_names",
    "default_scenario",
    "load_scenario",
    "simulate",
]
