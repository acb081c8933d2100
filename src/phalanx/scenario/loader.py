"""Scenario files (TOML) in and out; errors name the file, the field and the expectation."""

from __future__ import annotations

import re
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

from phalanx.errors import ConfigError
from phalanx.io.text import read_text_file

if TYPE_CHECKING:  # pragma: no cover
    from pydantic import BaseModel, ValidationError

    from phalanx.scenario.model import Scenario

# Pydantic and the model load on first validation: listing built-in scenarios stays instant.
M = TypeVar("M", bound="BaseModel")

_BUILTIN_PACKAGE = "phalanx.scenarios"


_UNION_TAG = re.compile(r"^(bool|int|float|str|list|dict|tuple|none|literal)(\[.*\])?$", re.I)


def _one_per_union(items: list[Any]) -> list[Any]:
    """Pydantic reports a value failing a union (``bool | int | float | str``) once per
    member, the member's name last in the location; keep one, the most telling (a broken
    constraint such as "finite number" over a mere type mismatch), at the field's location."""
    groups: dict[tuple[Any, ...], list[Any]] = {}
    for item in items:
        loc = tuple(item["loc"])
        tagged = bool(loc) and isinstance(loc[-1], str) and _UNION_TAG.match(loc[-1])
        key = (loc[:-1], repr(item.get("input"))) if tagged else (loc, id(item))
        groups.setdefault(key, []).append(item)
    out = []
    for (parent, _), group in groups.items():
        if len(group) < 2:
            out.extend(group)
            continue
        best = min(group, key=lambda i: i["type"].endswith(("_type", "_parsing")))
        out.append({**best, "loc": parent})
    return out


def format_validation_error(error: ValidationError, source: str) -> str:
    """One line per problem: ``source: field.path: message (got value)``."""
    lines = []
    for item in _one_per_union(error.errors()):
        where = ".".join(str(p) for p in item["loc"]) or "(top level)"
        msg = item["msg"].removeprefix("Value error, ")
        if item["type"] == "extra_forbidden":
            msg = "unknown key (check spelling; see the documented fields)"
        elif item["type"] == "missing":
            msg = "required field is missing"
        got = item.get("input")
        echo = item["type"] not in ("missing", "extra_forbidden") and not isinstance(got, Mapping)
        shown = f" (got {got!r})" if echo else ""
        if len(shown) > 80:
            shown = shown[:77] + "...)"
        lines.append(f"{source}: {where}: {msg}{shown}")
    return "\n".join(lines)


def validate_mapping(model: type[M], data: Mapping[str, Any], source: str) -> M:
    """Validate ``data`` as ``model`` or raise :class:`ConfigError` naming ``source``."""
    from pydantic import ValidationError

    try:
        return model.model_validate(dict(data))
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, source)) from None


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
    """Checks that need more than the document: world launch targets within launcher reach
    (the planned drive), and the estimator's name and options (its options model)."""
    from phalanx.scenario.plan import launch_steps, launch_targets, plan_drive

    for r in range(scenario.n_rovers):
        solo = scenario.solo(r)
        plan = plan_drive(solo.rover)  # type: ignore[arg-type]
        launch_targets(solo, plan, launch_steps(solo, plan), source)
    check_estimator_options(scenario.estimator.name, scenario.estimator.options, source)
    return scenario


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
