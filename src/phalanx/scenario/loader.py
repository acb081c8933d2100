"""Scenario files (TOML) in and out; errors name the file, the field and the expectation."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from phalanx.errors import ConfigError
from phalanx.scenario.model import Scenario

M = TypeVar("M", bound=BaseModel)

_BUILTIN_PACKAGE = "phalanx.scenarios"


def format_validation_error(error: ValidationError, source: str) -> str:
    """One line per problem: ``source: field.path: message (got value)``."""
    lines = []
    for item in error.errors():
        where = ".".join(str(p) for p in item["loc"]) or "(top level)"
        msg = item["msg"]
        if item["type"] == "extra_forbidden":
            msg = "unknown key (check spelling; see the documented fields)"
        elif item["type"] == "missing":
            msg = "required field is missing"
        got = item.get("input")
        shown = "" if item["type"] in ("missing", "extra_forbidden") else f" (got {got!r})"
        if len(shown) > 80:
            shown = shown[:77] + "...)"
        lines.append(f"{source}: {where}: {msg}{shown}")
    return "\n".join(lines)


def validate_mapping(model: type[M], data: Mapping[str, Any], source: str) -> M:
    """Validate ``data`` as ``model`` or raise :class:`ConfigError` naming ``source``."""
    try:
        return model.model_validate(dict(data))
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source)) from None


def read_toml(path: Path) -> dict[str, Any]:
    """Parse a TOML file or raise :class:`ConfigError` naming it."""
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def load_model(model: type[M], path: str | Path) -> M:
    """Read and validate a TOML file as ``model``."""
    path = Path(path)
    return validate_mapping(model, read_toml(path), str(path))


def builtin_scenario_names() -> list[str]:
    """Names of the scenarios shipped with phalanx."""
    files = resources.files(_BUILTIN_PACKAGE).iterdir()
    return sorted(f.name.removesuffix(".toml") for f in files if f.name.endswith(".toml"))


def load_scenario(source: str | Path) -> Scenario:
    """Load a scenario from a TOML path or by built-in name (``phalanx scenarios`` lists them)."""
    path = Path(source)
    if path.suffix == ".toml" or path.is_file():
        return _checked(load_model(Scenario, path), str(path))
    name = str(source)
    if name not in builtin_scenario_names():
        raise ConfigError(
            f"{name}: neither a scenario file nor a built-in scenario "
            f"(built-ins: {', '.join(builtin_scenario_names())})"
        )
    resource = resources.files(_BUILTIN_PACKAGE) / f"{name}.toml"
    with resources.as_file(resource) as real_path:
        return _checked(load_model(Scenario, real_path), name)


def _checked(scenario: Scenario, source: str) -> Scenario:
    """Checks that need the planned drive (world launch targets within launcher reach)."""
    from phalanx.scenario.plan import launch_steps, launch_targets, plan_drive

    plan = plan_drive(scenario.rover)
    launch_targets(scenario, plan, launch_steps(scenario, plan), source)
    return scenario


def default_scenario() -> Scenario:
    """The built-in default: 15 nodes along a ~200 m drive (thesis fig. 23 kind)."""
    return load_scenario("default")
