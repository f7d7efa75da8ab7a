"""One error format for every 4xx (and 5xx): RFC 9457 problem details naming the field.

``{"type", "title", "status", "detail", "field", "errors": [{"field", "message"}]}`` with
``Content-Type: application/problem+json``. ``field`` is where the problem is: ``body.name``,
``body[3].joints_deg``, ``query.limit``, ``path.cell_id``, ``header.Authorization``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from sqlalchemy.exc import DataError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException

PROBLEM_JSON = "application/problem+json"
PROBLEM_BASE = "https://multical.example/problems/"
log = logging.getLogger("app.errors")

_TITLES = {
    400: "Bad request",
    401: "Not authenticated",
    403: "Forbidden",
    404: "Not found",
    405: "Method not allowed",
    409: "Conflict",
    413: "Payload too large",
    415: "Unsupported media type",
    422: "Invalid input",
    429: "Too many requests",
    500: "Internal server error",
    503: "Service unavailable",
}
_TYPES = {401: "unauthenticated", 403: "forbidden", 404: "not-found", 409: "conflict"}


class FieldProblem(BaseModel):
    field: str
    message: str


class Problem(BaseModel):
    """RFC 9457 problem details, with the field at fault (OpenAPI: every 4xx and 5xx)."""

    type: str
    title: str
    status: int
    detail: str
    field: str
    errors: list[FieldProblem]
    instance: str | None = None


_PROBLEM_CONTENT = {
    "application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}
}
PROBLEM_RESPONSES: dict[int | str, dict[str, Any]] = {
    "4XX": {
        "model": Problem,
        "description": "problem+json naming the field",
        "content": _PROBLEM_CONTENT,
    },
    "5XX": {"model": Problem, "description": "problem+json", "content": _PROBLEM_CONTENT},
}


class ProblemError(Exception):
    """Raise from services and dependencies: becomes a problem+json response."""

    def __init__(
        self,
        status: int,
        detail: str,
        *,
        field: str,
        title: str | None = None,
        type_: str | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(detail)
        self.status, self.detail, self.field = status, detail, field
        self.title = title or _TITLES.get(status, "Error")
        self.type = type_ or _TYPES.get(status, "invalid-input" if status == 422 else "error")
        self.headers = headers


def not_found(what: str, field: str) -> ProblemError:
    return ProblemError(404, f"{what} does not exist (or is not yours)", field=field)


def problem_response(
    status: int,
    detail: str,
    field: str,
    *,
    title: str | None = None,
    type_: str | None = None,
    errors: Sequence[dict[str, Any]] | None = None,
    headers: dict[str, str] | None = None,
    instance: str | None = None,
) -> JSONResponse:
    body: dict[str, Any] = {
        "type": PROBLEM_BASE + (type_ or _TYPES.get(status, "error")),
        "title": title or _TITLES.get(status, "Error"),
        "status": status,
        "detail": detail,
        "field": field,
        "errors": list(errors) if errors else [{"field": field, "message": detail}],
    }
    if instance:
        body["instance"] = instance
    return JSONResponse(body, status_code=status, media_type=PROBLEM_JSON, headers=headers)


def location(loc: Sequence[Any]) -> str:
    """``("body", 3, "joints_deg")`` -> ``body[3].joints_deg``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out or "body"


def install(app: FastAPI) -> None:
    @app.exception_handler(ProblemError)
    async def _problem(request: Request, exc: ProblemError) -> JSONResponse:
        return problem_response(
            exc.status,
            exc.detail,
            exc.field,
            title=exc.title,
            type_=exc.type,
            headers=exc.headers,
            instance=request.url.path,
        )

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = []
        for err in exc.errors():
            loc = err.get("loc", ())
            if loc and loc[0] == "header":
                loc = ("header", str(loc[1]).replace("_", "-").title(), *loc[2:])
            if err.get("type") in ("json_invalid", "model_attributes_type") and len(loc) <= 2:
                loc = ("body",)
            errors.append({"field": location(loc), "message": err.get("msg", "invalid")})
        first = errors[0] if errors else {"field": "body", "message": "invalid input"}
        return problem_response(
            422,
            f"{first['field']}: {first['message']}",
            first["field"],
            type_="invalid-input",
            errors=errors,
            instance=request.url.path,
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        # 400: the body could not be read (e.g. not UTF-8)
        field = {400: "body", 404: "path", 405: "method"}.get(exc.status_code, "request")
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        if exc.status_code == 404 and detail == "Not Found":
            detail = f"no route {request.url.path}"
        if exc.status_code == 405:
            detail = f"{request.method} is not allowed on {request.url.path}"
        return problem_response(
            exc.status_code,
            detail,
            field,
            headers=getattr(exc, "headers", None),
            instance=request.url.path,
        )

    @app.exception_handler(DataError)
    async def _refused_by_database(request: Request, exc: DataError) -> JSONResponse:
        """A value the schema let through but the database refuses (PostgreSQL: a NUL
        character in text, a number out of its range): the input's fault, so a 422."""
        reason = str(exc.orig).strip().splitlines()[0] if exc.orig else "invalid value"
        nul = (k for k, v in request.query_params.multi_items() if "\x00" in v or "\x00" in k)
        field = next((f"query.{k}" for k in nul), "body")
        return problem_response(
            422, f"the database refuses a value: {reason}", field, instance=request.url.path
        )

    @app.exception_handler(PoolTimeout)
    async def _busy(request: Request, exc: PoolTimeout) -> JSONResponse:
        """Every pooled connection stayed busy past the pool timeout: overload, not a bug."""
        log.warning("database pool exhausted on %s %s", request.method, request.url.path)
        return problem_response(
            503,
            "the database is busy (every connection in use); retry shortly",
            "request",
            headers={"Retry-After": "1"},
            instance=request.url.path,
        )

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem_response(
            500, "internal error (logged on the server)", "request", instance=request.url.path
        )
