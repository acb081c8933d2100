"""Validating a mapping as a configuration model, with one line per problem.

No heavy import at module level (pydantic loads on the first validation), so that commands
that only list things stay instant.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, TypeVar

from phalanx.errors import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    from pydantic import BaseModel, ValidationError

M = TypeVar("M", bound="BaseModel")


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
