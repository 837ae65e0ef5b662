"""The base of every params model a user writes in YAML: frozen, unknown keys rejected, and
numbers strict where YAML makes mistakes easy (``true`` is not 1 for a number field, nor inside a
list of numbers, and NaN or infinity is no value a stage can use)."""

from __future__ import annotations

import collections.abc
import json
import types
import typing
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationInfo, field_validator


SEQUENCES = (list, tuple, set, frozenset, collections.abc.Sequence)


def _members(annotation: Any) -> tuple[Any, ...]:
    """The types a field's annotation admits: a union's members, ``Annotated`` unwrapped."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _members(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        return tuple(m for a in typing.get_args(annotation) for m in _members(a))
    return (annotation,)


def takes_number_not_bool(annotation: Any) -> bool:
    """True when a field's type admits int or float but not bool (``int``, ``float | None``, ...)."""
    members = _members(annotation)
    return bool({int, float} & set(members)) and bool not in members


def _items(member: Any, value: Any) -> list[tuple[Any, Any]]:
    """(item annotation, item) pairs of a list, tuple or dict value of annotation ``member``."""
    origin, args = typing.get_origin(member), typing.get_args(member)
    if origin in SEQUENCES and isinstance(value, (list, tuple)):
        if origin is tuple and args and args[-1] is not Ellipsis:
            return list(zip(args, value))
        return [(args[0] if args else Any, v) for v in value]
    if origin in (dict, collections.abc.Mapping) and isinstance(value, dict) and len(args) == 2:
        return [(args[1], v) for v in value.values()]
    return []


def bool_for_number(annotation: Any, value: Any) -> bool:
    """True when ``value`` holds a bool where ``annotation`` wants a number, the value itself or
    an item of a list, tuple or dict (``thresholds: [0.1, true]``)."""
    if isinstance(value, bool):
        return takes_number_not_bool(annotation)
    return any(bool_for_number(a, v) for m in _members(annotation) for a, v in _items(m, value))


class StrictModel(BaseModel):
    """Frozen, ``extra="forbid"``, no NaN or infinity, no bool where a number is expected."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bools_for_numbers(cls, value: Any, info: ValidationInfo) -> Any:
        if bool_for_number(cls.model_fields[info.field_name].annotation, value):
            got = str(value).lower() if isinstance(value, bool) else f"true/false among {json.dumps(value, default=str)}"
            raise ValueError(f"expected a number, got {got}")
        return value
