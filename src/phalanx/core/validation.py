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


_UNION_TAG = re.compile(
    r"^(bool|int|float|str|list|dict|tuple|none|literal|constrained-\w+|function-\w+)(\[.*\])?$",
    re.I)
_MISMATCH = ("_type", "_parsing", "literal_error")
_SHOULD = "Input should be "


def _one_per_union(items: list[Any]) -> list[Any]:
    """Pydantic reports a value failing a union (``bool | int | float | str``) once per
    member, the member's name last in the location; keep one line at the field's location:
    a broken constraint such as "finite number" if a member's type matched, else every
    member's expectation joined with "or" (``a valid number or 'auto'``)."""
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
        constraints = [i for i in group if not i["type"].endswith(_MISMATCH)]
        if constraints:
            out.append({**constraints[0], "loc": parent})
            continue
        wanted = list(dict.fromkeys(i["msg"].removeprefix(_SHOULD) for i in group))
        out.append({**group[0], "loc": parent, "msg": _SHOULD + " or ".join(wanted)})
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
