"""A scenario as TOML that :func:`phalanx.scenario.load_scenario` reads back."""

from __future__ import annotations

from phalanx.errors import ConfigError
from phalanx.scenario.model import Scenario


def scenario_toml(scenario: Scenario) -> str:
    """TOML text of ``scenario``: defaults and unset fields left out, so the file shows only
    what the plan chooses."""
    try:
        import tomli_w
    except ImportError:
        raise ConfigError("writing TOML needs 'tomli-w': pip install 'phalanx[plan]'") from None
    data = scenario.model_dump(mode="json", exclude_none=True, exclude_defaults=True)
    data["rover"] = scenario.rover.model_dump(mode="json", exclude_none=True)
    data["name"] = scenario.name
    return tomli_w.dumps(data)
