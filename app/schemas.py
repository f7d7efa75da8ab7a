"""Shared schema pieces: ORM-readable base, finite numbers, the audit entry."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Any

from annotated_types import Ge, Le
from pydantic import BaseModel, ConfigDict, Field

Finite = Annotated[float, Field(allow_inf_nan=False)]
Name = Annotated[str, Field(min_length=1, max_length=100)]
# an id in a path, query or body: within the databases' INTEGER (PostgreSQL: 32 bits), so a
# larger number is a 422 naming the field rather than an overflow in the driver (a 500)
MAX_ID = 2**31 - 1
Id = Annotated[int, Ge(1), Le(MAX_ID)]


class ORM(BaseModel):
    model_config = ConfigDict(from_attributes=True)


class Strict(BaseModel):
    """Request bodies: unknown fields are refused, naming them."""

    model_config = ConfigDict(extra="forbid")


class AuditOut(ORM):
    id: int
    at: dt.datetime
    actor_user_id: int | None
    action: str
    entity_type: str
    entity_id: int | None
    details: dict[str, Any]


def require_finite(value: Any, field: str) -> None:
    """422 naming the first NaN or infinity inside a free-form JSON document (``dict[str,
    Any]`` fields have no schema to refuse them; stored, they would break its export)."""
    import math

    from app.errors import ProblemError

    if isinstance(value, float) and not math.isfinite(value):
        raise ProblemError(422, f"is {value}; every number must be finite", field=field)
    if isinstance(value, dict):
        for key, item in value.items():
            require_finite(item, f"{field}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            require_finite(item, f"{field}[{i}]")
