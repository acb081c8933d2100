"""Validated scenario configuration and the built-in scenarios."""

from phalanx.scenario.loader import (
    builtin_scenario_names,
    default_scenario,
    load_model,
    load_scenario,
    validate_mapping,
)
from phalanx.scenario.model import (
    AnchoringConfig,
    Command,
    EstimatorConfig,
    MetricsConfig,
    NodePlan,
    NoiseConfig,
    RangingConfig,
    RoverConfig,
    Scenario,
)

__all__ = [
    "AnchoringConfig",
    "Command",
    "EstimatorConfig",
    "MetricsConfig",
    "NodePlan",
    "NoiseConfig",
    "RangingConfig",
    "RoverConfig",
    "Scenario",
    "builtin_scenario_names",
    "default_scenario",
    "load_model",
    "load_scenario",
    "validate_mapping",
]
