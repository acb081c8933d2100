"""Validated scenario configuration and the built-in scenarios.

Names are imported on first use (module ``__getattr__``): listing the built-in scenarios
does not load Pydantic.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from phalanx._lazy import lazy_getattr

if TYPE_CHECKING:  # pragma: no cover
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

_LOADER = {"builtin_scenario_names", "default_scenario", "load_model", "load_scenario",
           "validate_mapping"}
__getattr__ = lazy_getattr(__name__, {
    name: "phalanx.scenario.loader" if name in _LOADER else "phalanx.scenario.model"
    for name in __all__
})
