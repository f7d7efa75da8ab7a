"""Shared schema pieces: ORM-readable base, finite numbers, strict ids and timestamps, the
audit entry."""

from __future__ import annotations

import datetime as dt
import math
import re
from typing import Annotated, Any

from annotated_types import Ge, Le
from pydantic import AfterValidator, AwareDatetime, BaseModel, BeforeValidator, ConfigDict, Field
from pydantic import Strict as StrictType

from app.errors import ProblemError

Finite = Annotated[float, Field(allow_inf_nan=False)]
Name = Annotated[str, Field(min_length=1, max_length=100)]
# an id in a path, query or body: within the databases' INTEGER (PostgreSQL: 32 bits), so a
# larger number is a 422 naming the field rather than an overflow in the driver (a 500)
MAX_ID = 2**31 - 1
_CANONICAL_INT = re.compile(r"0|-?[1-9][0-9]*")  # the bounds below name 0 and negatives


def _canonical_id(value: Any) -> Any:
    # a path or query id arrives as text, which int() would take as "0001", "+5" or "5 "
    if isinstance(value, str) and not _CANONICAL_INT.fullmatch(value):
        raise ValueError(
            f"{value!r} is not an id: send its digits alone, without leading zeros, a sign or "
            "spaces, e.g. 5"
        )
    return value


Id = Annotated[int, BeforeValidator(_canonical_id), Ge(1), Le(MAX_ID)]
# an id in a JSON body: a JSON integer only (not "1", not 1.0)
BodyId = Annotated[int, StrictType(), Ge(1), Le(MAX_ID)]
# a joint angle a robot can reach: finite, within ten turns either way (1e308 is no angle)
JOINT_LIMIT_DEG = 3600.0
JointDeg = Annotated[float, Field(allow_inf_nan=False, ge=-JOINT_LIMIT_DEG, le=JOINT_LIMIT_DEG)]
# every timestamp the API takes: an RFC 3339 string with its zone ("Z" or "+02:00"); a naive
# one, a unix number or one outside these years is a 422 naming the field (the database
# layer raises on a naive datetime, which was a 500)
EARLIEST = dt.datetime(2000, 1, 1, tzinfo=dt.UTC)
LATEST = dt.datetime(2100, 1, 1, tzinfo=dt.UTC)


_RFC3339_START = re.compile(r"\d{4}-\d\d-\d\d[Tt ]\d\d:\d\d")  # not "1700000000"


def _rfc3339_text(value: Any) -> Any:
    # FastAPI validates a parsed body in Python mode, where strict=True would refuse strings
    if isinstance(value, dt.datetime):
        return value
    if not isinstance(value, str) or not _RFC3339_START.match(value):
        raise ValueError("send a string in RFC 3339 with its zone, e.g. 2026-12-12T06:00:00Z")
    return value


def _plausible(value: dt.datetime) -> dt.datetime:
    if not EARLIEST <= value < LATEST:
        raise ValueError(
            f"{value.isoformat()} is outside {EARLIEST.year}..{LATEST.year - 1}; send the "
            "time of the event in RFC 3339 with its zone, e.g. 2026-12-12T06:00:00Z"
        )
    return value


Timestamp = Annotated[AwareDatetime, BeforeValidator(_rfc3339_text), AfterValidator(_plausible)]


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
    if isinstance(value, float) and not math.isfinite(value):
        raise ProblemError(422, f"is {value}; every number must be finite", field=field)
    if isinstance(value, dict):
        for key, item in value.items():
            require_finite(item, f"{field}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            require_finite(item, f"{field}[{i}]")
