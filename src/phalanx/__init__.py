"""phalanx: range-only wireless-sensor-network SLAM for planetary rovers.

Library entry points::

    import phalanx
    scenario = phalanx.load_scenario("default")      # or a path to a TOML file
    result = phalanx.simulate(scenario, seed=7)
    result.metrics.rover_rmse_m, result.metrics.node_rmse_m
"""

from phalanx.errors import ConfigError, DataError, PhalanxError
from phalanx.scenario import Scenario, builtin_scenario_names, default_scenario, load_scenario
from phalanx.simulation.run import SimulationResult, simulate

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
