"""/api/v1/gateway: the contract of design.md, for a cell's gateway token only."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Header, Request, Response, status
from fastapi.exceptions import RequestValidationError
from pydantic import TypeAdapter, ValidationError
from starlette.concurrency import run_in_threadpool

from app import reactions
from app.deps import GatewayCell, QueueDep, SessionDep, SettingsDep
from app.errors import ProblemError
from app.gateway import repository, service
from app.gateway.schemas import (
    CellStatus,
    FailIn,
    HeartbeatIn,
    IngestOut,
    JobOffer,
    JobState,
    ReadingIn,
)
from app.models import utcnow
from app.schemas import Id

router = APIRouter(prefix="/api/v1/gateway", tags=["gateway"])
IdempotencyKey = Annotated[
    str,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=200,
        description="one per batch; a retry with the same key stores nothing twice",
    ),
]
_READINGS = TypeAdapter(list[ReadingIn])
_READINGS_BODY = {
    "required": True,
    "content": {
        "application/json": {"schema": {"type": "array", "items": ReadingIn.model_json_schema()}}
    },
}


def _too_many(n: int | str, most: int) -> ProblemError:
    return ProblemError(
        413,
        f"{n} readings; post at most {most} at a time (MULTICAL_MAX_READINGS_PER_POST)",
        field="body",
    )


def _parse(raw: bytes) -> Any:
    try:
        return json.loads(raw.decode("utf-8"))  # not json.loads(bytes): it guesses UTF-16
    except UnicodeDecodeError:
        raise ProblemError(400, "the body is not UTF-8 JSON", field="body") from None
    except json.JSONDecodeError as exc:
        raise RequestValidationError(
            [{"type": "json_invalid", "loc": ("body", exc.pos), "msg": f"JSON: {exc.msg}"}]
        ) from None


def _validate(data: Any) -> list[ReadingIn]:
    try:
        return _READINGS.validate_python(data)
    except ValidationError as exc:
        errors = [{**e, "loc": ("body", *e["loc"])} for e in exc.errors(include_context=False)]
        raise RequestValidationError(errors) from None


@dataclass(frozen=True)
class Batch:
    """A batch as parsed, or why it was refused; raised by the route only after the caller
    is authenticated (a wrong credential is a 401 whatever the body)."""

    readings: list[ReadingIn]
    refusal: Exception | None = None

    def get(self) -> list[ReadingIn]:
        if self.refusal is not None:
            raise self.refusal
        return self.readings


async def readings_body(request: Request, settings: SettingsDep) -> Batch:
    """The batch, counted before it is parsed and parsed before it is validated, off the
    event loop: a batch over the limit costs a byte count, not a parse (another cell's
    heartbeat waited seconds behind one: docs/benchmarks.md). Its size was capped, and for
    a large one the credentials checked, before it was read (app.system.limits)."""
    raw = await request.body()
    most = settings.max_readings_per_post
    try:
        if raw.count(b'"target_id"') > most:  # each reading names its target once
            raise _too_many("more than " + str(most), most)
        data = await run_in_threadpool(_parse, raw)
        if isinstance(data, list) and len(data) > most:
            raise _too_many(len(data), most)
        return Batch(await run_in_threadpool(_validate, data))
    except (ProblemError, RequestValidationError) as exc:
        return Batch([], exc)


@router.get(
    "/next-job",
    response_model=JobOffer,
    responses={204: {"description": "nothing is due (or the robot is busy)"}},
)
def next_job(db: SessionDep, cell: GatewayCell, settings: SettingsDep) -> JobOffer | Response:
    offer = service.offer(db, cell, settings.heartbeat_timeout_s)
    return offer if offer is not None else Response(status_code=status.HTTP_204_NO_CONTENT)


@router.post(
    "/jobs/{job_id}/readings",
    response_model=IngestOut,
    status_code=201,
    responses={
        200: {
            "model": IngestOut,
            "description": "a retry: what the first post with this key stored",
        }
    },
    openapi_extra={"requestBody": _READINGS_BODY},
)
def post_readings(
    batch: Annotated[Batch, Depends(readings_body)],  # first: read before the session opens
    job_id: Id,
    db: SessionDep,
    cell: GatewayCell,
    request: Request,
    response: Response,
    idempotency_key: IdempotencyKey,
) -> IngestOut:
    if not idempotency_key.isascii() or not idempotency_key.isprintable():
        raise ProblemError(
            422,
            "use printable ASCII for the Idempotency-Key (e.g. a UUID); header values are "
            "bytes and other characters would not come back as sent",
            field="header.Idempotency-Key",
        )
    readings = batch.get()
    if not readings:
        raise ProblemError(
            422, "post at least one reading (an empty batch would use up its key)", field="body"
        )
    out = service.ingest(db, cell, job_id, idempotency_key, readings)
    if out.replayed:
        response.status_code = status.HTTP_200_OK
    else:
        request.app.state.metrics.readings.inc(out.stored)
    return out


@router.post("/jobs/{job_id}/complete", response_model=JobState)
def complete(job_id: Id, db: SessionDep, cell: GatewayCell, queue: QueueDep) -> JobState:
    """Every target needs its reading first. A check is then evaluated on the task queue; a
    recalibration's position advances its workflow."""
    job = service.complete(db, cell, job_id)
    reactions.job_completed(db, queue, job)  # idempotent: a retried complete reacts again
    return JobState(job_id=job.id, state=job.state, n_readings=repository.n_readings(db, job.id))


@router.post("/jobs/{job_id}/fail", response_model=JobState)
def fail(job_id: Id, body: FailIn, db: SessionDep, cell: GatewayCell) -> JobState:
    job = service.fail(db, cell, job_id, body.reason)
    reactions.job_failed(db, job, body.reason)
    return JobState(job_id=job.id, state=job.state, n_readings=repository.n_readings(db, job.id))


@router.get("/status", response_model=CellStatus)
def cell_status(db: SessionDep, cell: GatewayCell, settings: SettingsDep) -> CellStatus:
    """The cell's stop flag and alarm level (the PLC reads these). ``robot_state`` is the
    last heartbeat's, or ``unknown`` once that is older than MULTICAL_HEARTBEAT_TIMEOUT_S."""
    return CellStatus(
        cell_id=cell.id,
        stop_flag=cell.stop_flag,
        alarm_level=cell.alarm_level,
        robot_state=service.robot_state(cell, settings.heartbeat_timeout_s),
        job_pending=repository.has_work(db, cell.id),
        server_time=utcnow(),
    )


@router.post("/heartbeat", response_model=CellStatus)
def heartbeat(
    body: HeartbeatIn, db: SessionDep, cell: GatewayCell, settings: SettingsDep
) -> CellStatus:
    """The robot's state: idle | busy | fault. Answers with the status."""
    service.heartbeat(db, cell, body.state)
    return cell_status(db, cell, settings)
