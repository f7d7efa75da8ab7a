"""/api/v1/robots/{robot_id}/compensate, controller-program uploads and the robot's compensated
programs (their downloads byte for byte)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request
from fastapi.responses import Response
from starlette.concurrency import run_in_threadpool

from app.auth.principal import Acting
from app.db import Database, unit_of_work
from app.deps import CurrentProgrammerApart, CurrentReader, PageDep, SessionDep
from app.downloads import content_disposition
from app.errors import ProblemError
from app.pagination import Page
from app.programs import compute, parsing, repository, service
from app.programs.schemas import (
    JOINT_CHANGE_HELP,
    CompensateIn,
    CompensationOut,
    JointTargets,
    ProgramDetail,
    ProgramFormat,
    ProgramIn,
    ProgramOut,
    ProgramUploadOut,
    TargetIn,
)
from app.schemas import Id

router = APIRouter(prefix="/api/v1", tags=["compensation"])

_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": CompensateIn.model_json_schema()},
            "text/csv": {
                "schema": {"type": "string"},
                "example": "name,x_mm,y_mm,z_mm,roll_deg,pitch_deg,yaw_deg\np1,600,0,450,180,0,0\n",
            },
        },
    }
}


def _media(request: Request) -> str:
    return request.headers.get("content-type", "").split(";", 1)[0].strip().lower()


@router.post("/robots/{robot_id}/compensate", response_model=CompensationOut, openapi_extra=_BODY)
async def compensate(
    robot_id: Id,
    request: Request,
    user: CurrentProgrammerApart,
    version_id: Annotated[Id | None, Query(description="CSV body: the version to use")] = None,
    store: Annotated[bool, Query(description="CSV body: keep it as a program")] = False,
    name: Annotated[str | None, Query(min_length=1, max_length=100)] = None,
) -> CompensationOut:
    """Joints that reach Cartesian targets (base frame, mm, deg) with a parameter version of
    the robot (default: the active one; 409 when none is active), the corrected targets for
    a controller that keeps its nominal model, and the predicted residuals (mm). The body is
    JSON (``{targets, version_id?, store?, name?}``) or ``text/csv`` with the header
    ``x_mm,y_mm,z_mm[,roll_deg,pitch_deg,yaw_deg][,name][,j1_deg..j6_deg]`` (the options as
    query parameters then). At most 10 000 targets. ``store: true`` keeps it as a
    compensated program of the robot, which turns stale when another version is activated.
    The parse and the computation run holding no database session."""
    raw = await request.body()
    media = _media(request)
    if media == "text/csv":
        targets = await run_in_threadpool(parsing.parse_csv, raw)
        body = CompensateIn.model_construct(
            targets=targets, version_id=version_id, store=store, name=name
        )
        field = "query.version_id"
    elif media == "application/json" or media.endswith("+json"):
        if version_id is not None or store or name is not None:
            raise ProblemError(
                422,
                "with a JSON body, give version_id, store and name in the body",
                field="query.version_id" if version_id is not None else "query.store",
            )
        body = await run_in_threadpool(parsing.parse_json, raw)
        field = "body.version_id"
    else:
        raise ProblemError(
            415,
            "send the targets as JSON ('Content-Type: application/json') or as CSV "
            "('Content-Type: text/csv')",
            field="header.Content-Type",
        )
    database: Database = request.app.state.database
    async with database.turn(write=False):
        basis = await run_in_threadpool(_basis, database, robot_id, body.version_id, field)
    out = await run_in_threadpool(compute.compute, basis, body.targets)
    if body.store:
        async with database.turn(write=True):
            out.program_id = await run_in_threadpool(
                _store, database, out, body.targets, body.name, user
            )
    return out


def _basis(database: Database, robot_id: int, version_id: int | None, field: str) -> Any:
    with database.session(write=False) as db:
        return compute.basis(db, robot_id, version_id, field)


def _store(
    database: Database, out: CompensationOut, targets: list[TargetIn], name: str | None, by: Acting
) -> int:
    with unit_of_work(database) as db:
        actor = by.user(db)
        return service.store(db, out, targets, name, actor).id


_PROGRAM_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "text/plain": {
                "schema": {"type": "string"},
                "example": "MODULE Seam\n  CONST robtarget p1 := [[600,0,450],[0,0,1,0],"
                "[0,0,0,0],[9E+09,9E+09,9E+09,9E+09,9E+09,9E+09]];\nENDMODULE\n",
            },
            "application/json": {"schema": ProgramIn.model_json_schema()},
        },
    }
}


@router.post(
    "/robots/{robot_id}/programs",
    response_model=ProgramUploadOut,
    status_code=201,
    openapi_extra=_PROGRAM_BODY,
)
async def upload_program(
    robot_id: Id,
    request: Request,
    user: CurrentProgrammerApart,
    name: Annotated[
        str | None, Query(min_length=1, max_length=100, description="text body: its file name")
    ] = None,
    format: Annotated[
        ProgramFormat | None, Query(description="text body: default from the name's extension")
    ] = None,
    version_id: Annotated[Id | None, Query(description="text body: the version to use")] = None,
    joint_targets: Annotated[
        JointTargets | None,
        Query(
            description="text body: as-taught (default; joint targets kept byte for byte) or "
            "nominal (computed with the nominal model: compensated)"
        ),
    ] = None,
    max_joint_change_deg: Annotated[
        float | None, Query(gt=0, le=360, description=f"text body: {JOINT_CHANGE_HELP}")
    ] = None,
) -> ProgramUploadOut:
    """Compensate a controller program (ABB RAPID, KUKA KRL, Universal Robots script) with a
    parameter version of the robot (default: the active one; 409 when none is active) and
    keep it as a compensated program. The body is the program as ``text/plain`` (UTF-8, its
    bytes kept) with ``name`` (its file name), ``format`` (default: from the name's
    extension: .mod/.modx/.prg rapid, .dat krl, .script/.urscript urscript), ``version_id``
    and ``joint_targets`` as query parameters; or JSON ``{text, name, format?, version_id?,
    joint_targets?}``. Every Cartesian target is rewritten for the controller's nominal model;
    the joint targets are kept (``joint_targets`` as-taught, the default: taught on the robot)
    or, nominal (computed offline with the nominal model), compensated too; every other byte
    as it was. The mode is stored with the program and a recompensation keeps it. The answer
    has the predicted residual (mm) and the largest joint change (deg) per target. A program
    the parser refuses, with a target out of reach, or with a target turning a joint more
    than ``max_joint_change_deg`` (default 5 deg: near a singularity), is a 422 naming its
    line and column; nothing is stored. A larger ``max_joint_change_deg`` is an explicit
    override: stored with the program (a recompensation keeps it) and audited.
    The parse and the computation run holding no database session."""
    raw = await request.body()
    media = _media(request)
    if media == "text/plain":
        if name is None:
            raise ProblemError(
                422, "give the program's file name, e.g. ?name=seam.mod", field="query.name"
            )
        text = await run_in_threadpool(parsing.decode_program, raw)
        fmt = parsing.program_format(format, name, "query.format")
        field, version_field = "body", "query.version_id"
        mode: JointTargets = joint_targets or "as-taught"
        limit = max_joint_change_deg
    elif media == "application/json" or media.endswith("+json"):
        given = {"name": name, "format": format, "version_id": version_id,
                 "joint_targets": joint_targets,
                 "max_joint_change_deg": max_joint_change_deg}  # fmt: skip
        if any(v is not None for v in given.values()):
            raise ProblemError(
                422,
                "with a JSON body, give name, format, version_id, joint_targets and "
                "max_joint_change_deg in the body",
                field=f"query.{next(k for k, v in given.items() if v is not None)}",
            )
        body: ProgramIn = await run_in_threadpool(parsing.parse_program_json, raw)
        text, name, version_id, mode = body.text, body.name, body.version_id, body.joint_targets
        limit = body.max_joint_change_deg
        fmt = parsing.program_format(body.format, name, "body.format")
        field, version_field = "body.text", "body.version_id"
    else:
        raise ProblemError(
            415,
            "send the program as its text ('Content-Type: text/plain') or as JSON "
            "('Content-Type: application/json')",
            field="header.Content-Type",
        )
    database: Database = request.app.state.database
    async with database.turn(write=False):
        basis = await run_in_threadpool(_basis, database, robot_id, version_id, version_field)
    comp = await run_in_threadpool(
        compute.compute_program, basis, text, fmt, field, 422, mode, limit
    )
    async with database.turn(write=True):
        stored = await run_in_threadpool(_store_program, database, comp, text, fmt, name, user)
    return ProgramUploadOut(**stored.model_dump(), targets=comp.targets)


def _store_program(
    database: Database,
    comp: compute.ProgramComputation,
    text: str,
    fmt: ProgramFormat,
    name: str,
    by: Acting,
) -> ProgramOut:
    with unit_of_work(database) as db:
        actor = by.user(db)
        program = service.store_program(db, comp, text, fmt, name, actor)
        return service.describe(repository.one_with_versions(db, program.id))


def _file(text: str, filename: str, kind: str) -> Response:
    media = "application/json" if kind == "targets" else "text/plain; charset=utf-8"
    return Response(
        text.encode("utf-8"),
        media_type=media,
        headers={"Content-Disposition": content_disposition(filename)},
    )


@router.get("/programs/{program_id}/download", response_class=Response)
def download_program(program_id: Id, db: SessionDep, user: CurrentReader) -> Response:
    """The compensated program, byte for byte, as a file (a controller program under its
    file name; a target set as the JSON of its answers). Check ``stale`` first: the PLC
    refuses one made for another version than the active one."""
    program = repository.get(db, program_id)
    return _file(program.compensated, service.file_name(program), program.kind)


@router.get("/programs/{program_id}/source", response_class=Response)
def download_source(program_id: Id, db: SessionDep, user: CurrentReader) -> Response:
    """The program as it was uploaded, byte for byte (a target set: the JSON of its targets)."""
    program = repository.get(db, program_id)
    return _file(program.source, service.file_name(program), program.kind)


@router.get("/robots/{robot_id}/programs", response_model=Page[ProgramOut])
def list_programs(
    robot_id: Id, db: SessionDep, user: CurrentReader, page: PageDep
) -> dict[str, Any]:
    """The robot's compensated programs, newest first; ``stale``: made for a version other
    than the active one (computed now: activating a version makes the others stale)."""
    total, items = service.programs_of(db, robot_id, page.limit, page.offset)
    return {"items": items, "total": total, "limit": page.limit, "offset": page.offset}


@router.get("/programs/{program_id}", response_model=ProgramDetail)
def get_program(program_id: Id, db: SessionDep, user: CurrentReader) -> ProgramDetail:
    """A compensated program with its source and compensated text (for ``targets``, the
    JSON of the targets and of the per-target answers)."""
    return service.program(db, program_id)


@router.post("/programs/{program_id}/recompensate", response_model=ProgramDetail)
async def recompensate(
    program_id: Id,
    request: Request,
    user: CurrentProgrammerApart,
    max_joint_change_deg: Annotated[
        float | None,
        Query(gt=0, le=360, description=f"{JOINT_CHANGE_HELP}; default: the program's own"),
    ] = None,
) -> ProgramDetail:
    """Compute the program again with the robot's active version (in place, audited with
    the version it replaced); one made for the active version is answered as it is. The
    joint-change limit is the program's own unless ``max_joint_change_deg`` gives another
    (stored with it; above the default an audited override). The computation runs holding no
    database session; 409 if another version was activated meanwhile, or if a target cannot
    be compensated (out of reach, off its branch, past the limit), naming its line."""
    database: Database = request.app.state.database
    async with database.turn(write=False):
        plan = await run_in_threadpool(_plan, database, program_id, max_joint_change_deg)
    if plan is not None:
        out = await run_in_threadpool(compute.recompute, plan)
        async with database.turn(write=True):
            await run_in_threadpool(_apply, database, plan, out, user)
    async with database.turn(write=False):
        return await run_in_threadpool(_read, database, program_id)


def _plan(
    database: Database, program_id: int, limit: float | None
) -> compute.Recompensation | None:
    with database.session(write=False) as db:
        return service.plan_recompensation(db, repository.get(db, program_id), limit)


def _apply(
    database: Database,
    plan: compute.Recompensation,
    out: CompensationOut | compute.ProgramComputation,
    by: Acting,
) -> None:
    with unit_of_work(database) as db:
        service.apply_recompensation(db, plan, out, by.user(db))


def _read(database: Database, program_id: int) -> ProgramDetail:
    with database.session(write=False) as db:
        return service.program(db, program_id)
