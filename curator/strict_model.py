"""The base of every params model a user writes in YAML: frozen, unknown keys rejected, and
numbers strict where YAML makes mistakes easy (``true`` is not 1 for a number field, and NaN or
infinity is no value a stage can use)."""

from __future__ import annotations

import types
import typing
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationInfo, field_validator


def takes_number_not_bool(annotation: Any) -> bool:
    """True when a field's type admits int or float but not bool (``int``, ``float | None``, ...)."""
    origin = typing.get_origin(annotation)
    members = typing.get_args(annotation) if origin in (typing.Union, types.UnionType) else (annotation,)
    return bool({int, float} & set(members)) and bool not in members


class StrictModel(BaseModel):
    """Frozen, ``extra="forbid"``, no NaN or infinity, no bool where a number is expected."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bools_for_numbers(cls, value: Any, info: ValidationInfo) -> Any:
        if isinstance(value, bool) and takes_number_not_bool(cls.model_fields[info.field_name].annotation):
            raise ValueError(f"expected a number, got {str(value).lower()}")
        return value
