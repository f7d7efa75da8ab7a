"""Operator routes for cells, robots, rods, fixtures and parameter versions."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, status
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from app import reactions
from app.db import Database, unit_of_work
from app.deps import (
    CurrentAdmin,
    CurrentOperator,
    CurrentOperatorApart,
    CurrentReader,
    CurrentViewer,
    PageDep,
    QueueDep,
    SessionDep,
)
from app.errors import ProblemError
from app.models import Cell, Fixture, ParameterVersion, Rod
from app.pagination import Page, paginate
from app.robots import gate, repository, schemas, service
from app.schemas import MAX_ID, Id

router = APIRouter(prefix="/api/v1")
CellFilter = Annotated[Id | None, Query(description="only this cell's")]
DeleteReason = Annotated[
    str,
    Query(
        min_length=3,
        max_length=1000,
        description="why it is deleted (recorded in the audit log with its values)",
    ),
]


@router.get("/cells", tags=["cells"], response_model=Page[schemas.CellOut])
def list_cells(db: SessionDep, user: CurrentViewer, page: PageDep) -> dict[str, Any]:
    return paginate(db, repository.cells_listing(), page.limit, page.offset)


@router.post("/cells", tags=["cells"], response_model=schemas.CellOut, status_code=201)
def create_cell(body: schemas.CellCreate, db: SessionDep, user: CurrentOperator) -> Cell:
    return service.create_cell(db, body)


@router.get("/cells/{cell_id}", tags=["cells"], response_model=schemas.CellOut)
def get_cell(cell_id: Id, db: SessionDep, user: CurrentViewer) -> Cell:
    return repository.get_cell(db, cell_id)


@router.patch("/cells/{cell_id}", tags=["cells"], response_model=schemas.CellOut)
def update_cell(
    cell_id: Id, body: schemas.CellUpdate, db: SessionDep, user: CurrentOperator
) -> Cell:
    return service.update_cell(db, repository.get_cell(db, cell_id), body)


@router.delete("/cells/{cell_id}", tags=["cells"], status_code=status.HTTP_204_NO_CONTENT)
def delete_cell(cell_id: Id, db: SessionDep, user: CurrentAdmin, request: Request) -> None:
    """Admins: deletes the cell with everything recorded for it, its gateway tokens too
    (audited)."""
    service.delete_cell(db, repository.get_cell(db, cell_id), user)
    reactions.cell_deleted(db, request.app.state.gateway_principals)


@router.get("/robot-models", tags=["robots"], response_model=Page[schemas.RobotModelOut])
def list_robot_models(
    db: SessionDep,
    user: CurrentViewer,
    page: PageDep,
    name: Annotated[str | None, Query(max_length=100, description="only this name's")] = None,
) -> dict[str, Any]:
    """Stored robot descriptions, every version (newest first per name)."""
    out = paginate(db, repository.robot_models_listing(name), page.limit, page.offset)
    out["items"] = [service.robot_model_out(r) for r in out["items"]]
    return out


@router.post(
    "/robot-models", tags=["robots"], response_model=schemas.RobotModelOut, status_code=201
)
async def create_robot_model(
    request: Request, body: schemas.RobotModelCreate, user: CurrentOperatorApart
) -> schemas.RobotModelOut:
    """Store a robot description (a preset, a multical.robot/1 file or a URDF) as the next
    version of its name; a 422 names the field (for a URDF: the joint) and the fix. The
    description is parsed and checked first, in a worker thread and holding no database
    session; the write session is opened only to store it."""
    parsed = await run_in_threadpool(service.parse_robot_model, body)
    database: Database = request.app.state.database
    async with database.turn(write=True):
        return await run_in_threadpool(_store_robot_model, database, body.name, parsed)


def _store_robot_model(
    database: Database, name: str, parsed: service.ParsedModel
) -> schemas.RobotModelOut:
    with unit_of_work(database) as db:
        return service.robot_model_out(service.store_robot_model(db, name, parsed))


@router.get("/robot-models/{model_id}", tags=["robots"], response_model=schemas.RobotModelOut)
def get_robot_model(model_id: Id, db: SessionDep, user: CurrentViewer) -> schemas.RobotModelOut:
    return service.robot_model_out(repository.get_robot_model(db, model_id))


@router.get("/robots", tags=["robots"], response_model=Page[schemas.RobotOut])
def list_robots(
    db: SessionDep, user: CurrentReader, page: PageDep, cell_id: CellFilter = None
) -> dict[str, Any]:
    out = paginate(db, repository.robots_listing(cell_id), page.limit, page.offset)
    out["items"] = [service.robot_out(db, r) for r in out["items"]]
    return out


@router.post("/robots", tags=["robots"], response_model=schemas.RobotOut, status_code=201)
def create_robot(
    body: schemas.RobotCreate, db: SessionDep, user: CurrentOperator
) -> schemas.RobotOut:
    """A new robot with its first levels (audited; changing them is an admin's PATCH)."""
    return service.robot_out(db, service.register_robot(db, body, user))


@router.get("/robots/{robot_id}", tags=["robots"], response_model=schemas.RobotOut)
def get_robot(robot_id: Id, db: SessionDep, user: CurrentReader) -> schemas.RobotOut:
    return service.robot_out(db, repository.get_robot(db, robot_id))


@router.patch("/robots/{robot_id}", tags=["robots"], response_model=schemas.RobotOut)
def update_robot(
    robot_id: Id, body: schemas.RobotUpdate, db: SessionDep, user: CurrentAdmin
) -> schemas.RobotOut:
    """Admins: the name and the warning and alarm levels (plant policy), with a ``reason``;
    audited with the old and new values. A verdict already recorded keeps the levels it was
    judged on: approving it under new levels needs a new validation."""
    robot = service.update_robot(db, repository.get_robot(db, robot_id), body, user)
    return service.robot_out(db, robot)


@router.delete("/robots/{robot_id}", tags=["robots"], status_code=status.HTTP_204_NO_CONTENT)
def delete_robot(robot_id: Id, db: SessionDep, user: CurrentAdmin) -> None:
    """Admins: deletes the robot with its versions, checks and alarms (audited)."""
    service.delete_robot(db, repository.get_robot(db, robot_id), user)


@router.get("/rods", tags=["rods"], response_model=Page[schemas.RodOut])
def list_rods(
    db: SessionDep, user: CurrentViewer, page: PageDep, cell_id: CellFilter = None
) -> dict[str, Any]:
    return paginate(db, repository.rods_listing(cell_id), page.limit, page.offset)


@router.post("/rods", tags=["rods"], response_model=schemas.RodOut, status_code=201)
def create_rod(body: schemas.RodCreate, db: SessionDep, user: CurrentAdmin) -> Rod:
    """Admins: the new rod becomes the cell's current one (its lengths set the TCP of every
    later check and calibration); replacing one needs a ``reason``; audited."""
    return service.add_rod(db, body, user)


@router.get("/rods/{rod_id}", tags=["rods"], response_model=schemas.RodOut)
def get_rod(rod_id: Id, db: SessionDep, user: CurrentViewer) -> Rod:
    return repository.get_rod(db, rod_id)


@router.delete("/rods/{rod_id}", tags=["rods"], status_code=status.HTTP_204_NO_CONTENT)
def delete_rod(rod_id: Id, reason: DeleteReason, db: SessionDep, user: CurrentAdmin) -> None:
    """Admins, with a ``reason`` (audited with the rod's values)."""
    service.delete_equipment(db, repository.get_rod(db, rod_id), user, reason)


@router.get("/fixtures", tags=["fixtures"], response_model=Page[schemas.FixtureOut])
def list_fixtures(
    db: SessionDep, user: CurrentViewer, page: PageDep, cell_id: CellFilter = None
) -> dict[str, Any]:
    return paginate(db, repository.fixtures_listing(cell_id), page.limit, page.offset)


@router.post("/fixtures", tags=["fixtures"], response_model=schemas.FixtureOut, status_code=201)
def create_fixture(body: schemas.FixtureCreate, db: SessionDep, user: CurrentAdmin) -> Fixture:
    """Admins: the new fixture (five measured positions) becomes the cell's current one;
    replacing one needs a ``reason``; audited with the old and new values."""
    return service.add_fixture(db, body, user)


@router.get("/fixtures/{fixture_id}", tags=["fixtures"], response_model=schemas.FixtureOut)
def get_fixture(fixture_id: Id, db: SessionDep, user: CurrentViewer) -> Fixture:
    return repository.get_fixture(db, fixture_id)


@router.delete("/fixtures/{fixture_id}", tags=["fixtures"], status_code=status.HTTP_204_NO_CONTENT)
def delete_fixture(
    fixture_id: Id, reason: DeleteReason, db: SessionDep, user: CurrentAdmin
) -> None:
    """Admins, with a ``reason`` (audited with the fixture's values)."""
    service.delete_equipment(db, repository.get_fixture(db, fixture_id), user, reason)


@router.get(
    "/robots/{robot_id}/parameter-versions",
    tags=["parameter versions"],
    response_model=Page[schemas.ParameterVersionOut],
)
def list_versions(
    robot_id: Id, db: SessionDep, user: CurrentReader, page: PageDep
) -> dict[str, Any]:
    repository.get_robot(db, robot_id)
    return paginate(db, repository.versions_listing(robot_id), page.limit, page.offset)


@router.post(
    "/robots/{robot_id}/parameter-versions",
    tags=["parameter versions"],
    response_model=schemas.ParameterVersionOut,
    status_code=201,
)
def create_version(
    robot_id: Id, body: schemas.ParameterVersionCreate, db: SessionDep, user: CurrentOperator
) -> ParameterVersion:
    """Record a calibration result (multical.result/1) as a candidate version."""
    return service.create_parameter_version(db, repository.get_robot(db, robot_id), body, user.id)


@router.get(
    "/parameter-versions/{version_id}",
    tags=["parameter versions"],
    response_model=schemas.ParameterVersionOut,
)
def get_version(version_id: Id, db: SessionDep, user: CurrentViewer) -> ParameterVersion:
    return repository.get_version(db, version_id)


@router.get("/parameter-versions/{version_id}/export", tags=["parameter versions"])
def export_version(version_id: Id, db: SessionDep, user: CurrentViewer) -> JSONResponse:
    """The multical.result/1 document, as a download."""
    version = repository.get_version(db, version_id)
    return JSONResponse(
        version.result,
        headers={
            "Content-Disposition": f'attachment; filename="robot{version.robot_id}'
            f'-v{version.version}.result.json"'
        },
    )


@router.get(
    "/parameter-versions/{version_id}/diff",
    tags=["parameter versions"],
    response_model=schemas.ParameterDiff,
)
def diff_version(
    version_id: Id,
    db: SessionDep,
    user: CurrentViewer,
    against: Annotated[
        str, Query(description="'nominal', 'active', or another version's id")
    ] = "nominal",
) -> schemas.ParameterDiff:
    """This version's MDH rows minus the base's (nominal, the active one, or a version id)."""
    version = repository.get_version(db, version_id)
    robot = repository.get_robot(db, version.robot_id, "path.version_id")
    if against == "nominal":
        return service.diff(robot.nominal_mdh, version.mdh, "nominal", f"version {version.version}")
    if against == "active":
        base = repository.active_version(db, robot.id)
        if base is None:
            raise ProblemError(404, "the robot has no active version", field="query.against")
    elif against.isascii() and against.isdigit() and 1 <= int(against) <= MAX_ID:
        base = repository.get_version(db, int(against), "query.against")
        if base.robot_id != version.robot_id:
            raise ProblemError(
                422, f"version {against} belongs to another robot", field="query.against"
            )
    else:
        raise ProblemError(
            422, "expected 'nominal', 'active' or a version id", field="query.against"
        )
    return service.diff(
        base.mdh, version.mdh, f"version {base.version}", f"version {version.version}"
    )


@router.post(
    "/parameter-versions/{version_id}/activate",
    tags=["parameter versions"],
    response_model=schemas.ParameterVersionOut,
)
def activate_version(
    version_id: Id,
    db: SessionDep,
    user: CurrentOperator,
    queue: QueueDep,
    body: schemas.ActivateIn | None = None,
) -> ParameterVersion:
    """Approve and activate through the approval gate (``GET .../verdict``): a version that
    fails it is refused (409) unless an admin sends ``override: true`` with a ``reason``
    (audited). The previous active version becomes superseded (this is also the rollback).
    New check targets are chosen for it on the task queue and its first check becomes the
    baseline; a recalibration's candidate is approved as its recalibration."""
    override = gate.Override(body.reason or "") if body is not None and body.override else None
    return reactions.activate_version(
        db, queue, repository.get_version(db, version_id), user, override
    )


@router.get(
    "/parameter-versions/{version_id}/verdict",
    tags=["parameter versions"],
    response_model=schemas.VerdictOut,
)
def version_verdict(version_id: Id, db: SessionDep, user: CurrentViewer) -> schemas.VerdictOut:
    """The version against the robot's lines, as the approval gate judges it."""
    verdict = gate.verdict(db, repository.get_version(db, version_id))
    return schemas.VerdictOut(**verdict.as_dict())


@router.post(
    "/parameter-versions/{version_id}/reject",
    tags=["parameter versions"],
    response_model=schemas.ParameterVersionOut,
)
def reject_version(version_id: Id, db: SessionDep, user: CurrentOperator) -> ParameterVersion:
    return service.reject(db, repository.get_version(db, version_id), user)
