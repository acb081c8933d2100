"""The configuration base of every validated setting (scenario, study, estimator options)."""

from __future__ import annotations

import types
import typing
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationInfo, field_validator

from phalanx.core.validation import format_validation_error, validate_mapping

__all__ = ["StrictModel", "format_validation_error", "validate_mapping"]


def _exact_type_problem(annotation: Any, value: Any) -> str | None:
    """Why ``value`` is not literally of ``annotation`` (None when it is, or when unsure).

    Pydantic's lax mode turns ``"yes"`` into True and ``"0.2"`` into 0.2; in a scenario
    file such a value is a mistake (a quoted number, a word for a switch) to be reported.
    Walks tuples and lists of numbers so that coordinates are held to the same rule.
    """
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        members = typing.get_args(annotation)
        if value is None and type(None) in members:
            return None
        problems = [_exact_type_problem(m, value) for m in members if m is not type(None)]
        return None if any(p is None for p in problems) else problems[0]
    if annotation is bool:  # NumPy's bool_ from a computed plan is a switch too
        kind = type(value)
        is_switch = isinstance(value, bool) or (kind.__module__ == "numpy"
                                                and kind.__name__ in ("bool", "bool_"))
        return None if is_switch else "expected true or false"
    if annotation in (int, float):
        if isinstance(value, bool | str | bytes):
            return "expected a number"
        return None
    if origin in (tuple, list) and isinstance(value, list | tuple):
        args = [a for a in typing.get_args(annotation) if a is not Ellipsis]
        for i, item in enumerate(value):
            inner = args[0] if origin is list or len(args) == 1 else args[min(i, len(args) - 1)]
            problem = _exact_type_problem(inner, item)
            if problem is not None:
                return f"item {i}: {problem}"
    return None


class StrictModel(BaseModel):
    """Frozen, no unknown keys, finite numbers only, no coercion of text to numbers or
    switches: a typo or an ``inf`` in a scenario file is an error, not a silent default."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _exact_types(cls, value: Any, info: ValidationInfo) -> Any:
        field = cls.model_fields.get(info.field_name or "")
        if field is not None:
            problem = _exact_type_problem(field.annotation, value)
            if problem is not None:
                raise ValueError(problem)
        return value

    @field_validator("*", mode="after")
    @classmethod
    def _no_negative_zero(cls, value: Any) -> Any:
        """``-0.0`` read as ``0.0``: it passes ``ge=0`` yet NumPy refuses it as a scale
        (``normal(0, -0.0)``: "scale < 0")."""
        if isinstance(value, float) and value == 0.0:
            return 0.0
        return value
