"""Scenario files (TOML) in and out; errors name the file, the field and the expectation."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from phalanx.core.validation import format_validation_error, validate_mapping
from phalanx.errors import ConfigError
from phalanx.io.text import read_text_file

if TYPE_CHECKING:  # pragma: no cover
    from pydantic import BaseModel

    from phalanx.scenario.model import Scenario

# Pydantic and the model load on first validation: listing built-in scenarios stays instant.
M = TypeVar("M", bound="BaseModel")

_BUILTIN_PACKAGE = "phalanx.scenarios"

__all__ = [  # format_validation_error and validate_mapping live in phalanx.core.validation
    "builtin_scenario_names",
    "check_estimator_options",
    "default_scenario",
    "format_validation_error",
    "load_model",
    "load_scenario",
    "read_toml",
    "validate_mapping",
]


MAX_CONFIG_BYTES = 10 * 1024**2
"""Largest scenario or study file read (the built-in ones are a few kB)."""


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file or raise :class:`ConfigError` naming it."""
    text = read_text_file(path, "TOML file", ConfigError, MAX_CONFIG_BYTES)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML: nested too deeply") from None


def load_model(model: type[M], path: str | Path) -> M:
    """Read and validate a TOML file as ``model``."""
    path = Path(path)
    return validate_mapping(model, read_toml(path), str(path))


def builtin_scenario_names() -> list[str]:
    """Names of the scenarios shipped with phalanx."""
    files = resources.files(_BUILTIN_PACKAGE).iterdir()
    return sorted(f.name.removesuffix(".toml") for f in files if f.name.endswith(".toml"))


def builtin_scenario_description(name: str) -> str:
    """The ``description`` of a built-in scenario, read without validating it (fast)."""
    resource = resources.files(_BUILTIN_PACKAGE) / f"{name}.toml"
    return str(tomllib.loads(resource.read_text("utf-8")).get("description", ""))


def load_scenario(source: str | Path) -> Scenario:
    """Load a scenario from a TOML path or by built-in name (``phalanx scenarios`` lists them)."""
    from phalanx.scenario.model import Scenario

    path = Path(source)
    if path.suffix == ".toml" or path.is_file():
        return _checked(load_model(Scenario, path), str(path), path.parent)
    name = str(source)
    if name not in builtin_scenario_names():
        raise ConfigError(
            f"{name}: neither a scenario file nor a built-in scenario "
            f"(built-ins: {', '.join(builtin_scenario_names())})"
        )
    resource = resources.files(_BUILTIN_PACKAGE) / f"{name}.toml"
    with resources.as_file(resource) as real_path:
        return _checked(load_model(Scenario, real_path), name, Path(real_path).parent)


def _checked(scenario: Scenario, source: str, folder: Path) -> Scenario:
    """Checks that need more than the document: world launch targets within launcher reach
    (the planned drive), and the estimator's name and options (its options model)."""
    from phalanx.scenario.plan import launch_steps, launch_targets, plan_drive

    scenario = _with_dem_path(scenario, source, folder)
    for r in range(scenario.n_rovers):
        solo = scenario.solo(r)
        plan = plan_drive(solo.rover)  # type: ignore[arg-type]
        launch_targets(solo, plan, launch_steps(solo, plan), source)
    check_estimator_options(scenario.estimator.name, scenario.estimator.options, source)
    return scenario


def _with_dem_path(scenario: Scenario, source: str, folder: Path) -> Scenario:
    """The scenario with a relative ``terrain.dem`` read from ``folder`` (the scenario
    file's); a ConfigError naming ``source`` when the file is not there."""
    terrain = scenario.terrain
    if terrain is None or terrain.dem is None:
        return scenario
    path = Path(terrain.dem).expanduser()
    if not path.is_absolute():
        path = folder / path
    if not path.is_file():
        raise ConfigError(f"{source}: terrain.dem: no such elevation model file {path}")
    return scenario.model_copy(
        update={"terrain": terrain.model_copy(update={"dem": str(path.resolve())})})


def check_estimator_options(name: str, options: Mapping[str, Any], source: str) -> None:
    """Raise :class:`ConfigError` naming ``source`` if estimator ``name`` is unknown or does
    not accept ``options`` (so a bad option fails before a simulation, not after it)."""
    from phalanx.estimators import available_estimators, estimator_class

    if name not in available_estimators():
        raise ConfigError(f"{source}: estimator.name: unknown estimator '{name}' "
                          f"(available: {', '.join(available_estimators())})")
    try:
        cls = estimator_class(name)
    except ConfigError:  # an optional dependency is missing: said when it is run
        return
    model = getattr(cls, "options_model", None)
    if model is not None:
        validate_mapping(model, options, f"{source}: estimator.options")


def default_scenario() -> Scenario:
    """The built-in default: 15 nodes along a ~200 m drive (thesis fig. 23 kind)."""
    return load_scenario("default")
