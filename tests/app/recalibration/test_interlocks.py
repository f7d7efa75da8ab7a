"""The mount interlock on both databases: a recalibration awaiting a mount stops the cell
(its stop flag set through the gateway's status), and a mount is confirmed only once the
gateway has reported the robot idle in a heartbeat answered with that flag, with no other job
on the cell; until then confirm-mount answers 409 saying why, and the recalibration's
``mount_waiting`` and ``next_action`` say the same. Real HTTP routes in process (TestClient),
the gateway's own heartbeat route, the real state machine (the plan's stored outcome)."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.models import AuditEntry, Recalibration
from app.recalibration import compute
from tests.support.api import assert_problem, make_job
from tests.support.world import TX90_LIMITS_OK_JOINTS, World

PLAN: dict[str, Any] = {  # what the planner stores (multical.plan/1), two positions
    "positions": [
        {"position": p, "targets": [{"joints_deg": TX90_LIMITS_OK_JOINTS}]} for p in (1, 2)
    ],
}


def _planned(db: Session, world: World) -> int:
    """A recalibration of robot A just planned: awaiting the mount at position 2 (home, 1,
    last), moved there by the plan task's own transition."""
    robot = world.robots["A"]
    recal = Recalibration(cell_id=robot.cell_id, robot_id=robot.id, n_configurations=2)
    db.add(recal)
    db.commit()
    inputs = compute.PlanInputs(recal.id, recal.attempt, None, None, None, home=1, n=2)
    compute.store_plan(db, inputs, PLAN)
    db.commit()
    return recal.id


def _heartbeat(client: TestClient, world: World, state: str) -> dict[str, Any]:
    r = client.post("/api/v1/gateway/heartbeat", json={"state": state}, headers=world.auth("A"))
    assert r.status_code == 200, r.text
    return dict(r.json())


def _get(client: TestClient, world: World, rid: int) -> dict[str, Any]:
    r = client.get(f"/api/v1/recalibrations/{rid}", headers=world.auth("viewer"))
    assert r.status_code == 200, r.text
    return dict(r.json())


def _mount(client: TestClient, world: World, rid: int) -> Any:
    return client.post(f"/api/v1/recalibrations/{rid}/confirm-mount", json={"position": 2},
                       headers=world.auth("operator"))  # fmt: skip


def test_a_recalibration_awaiting_a_mount_stops_the_cell_until_it_is_done(
    client: TestClient, db: Session, world: World
) -> None:
    assert _heartbeat(client, world, "busy")["stop_flag"] is False
    rid = _planned(db, world)
    assert _get(client, world, rid)["state"] == "awaiting_mount"
    assert _heartbeat(client, world, "busy")["stop_flag"] is True  # the PLC stops production
    other = client.get("/api/v1/gateway/status", headers=world.auth("B")).json()
    assert other["stop_flag"] is False  # only its own cell
    r = client.post(f"/api/v1/recalibrations/{rid}/cancel", json={"reason": "not today"},
                    headers=world.auth("operator"))  # fmt: skip
    assert r.status_code == 200, r.text
    assert (
        client.get("/api/v1/gateway/status", headers=world.auth("A")).json()["stop_flag"] is False
    )


def test_no_mount_while_the_robot_is_busy_then_one_once_it_is_stopped_and_idle(
    client: TestClient, db: Session, world: World
) -> None:
    rid = _planned(db, world)
    _heartbeat(client, world, "busy")
    out = _get(client, world, rid)
    assert "robot reports busy" in out["mount_waiting"], out
    assert "the PLC stops the cell at the next intermission" in out["mount_waiting"]
    assert out["next_action"] == out["mount_waiting"]  # no "Mount the device" while busy
    assert "Mount the device" not in out["next_action"]
    body = assert_problem(_mount(client, world, rid), 409, "path.recalibration_id")
    assert "robot reports busy" in body["detail"], body
    assert _get(client, world, rid)["state"] == "awaiting_mount"  # nothing moved
    assert client.get("/api/v1/gateway/next-job", headers=world.auth("A")).status_code == 204
    _heartbeat(client, world, "idle")  # the PLC stopped at its intermission
    out = _get(client, world, rid)
    assert out["mount_waiting"] is None
    assert out["next_action"].startswith("The cell is stopped for the mount")
    assert "Mount the device at position 2" in out["next_action"]
    assert _confirmations(db, rid) == []  # the refused confirmation left no entry
    r = _mount(client, world, rid)
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "measuring"
    offer = client.get("/api/v1/gateway/next-job", headers=world.auth("A"))
    assert offer.status_code == 200 and offer.json()["position"] == 2
    [entry] = _confirmations(db, rid)  # who let the robot move again, and where
    assert entry.actor_user_id == world.users["operator"].id
    assert entry.details == {"position": 2, "step": 1, "steps": 2, "by": "operator",
                             "cell_id": world.robots["A"].cell_id}  # fmt: skip


def test_a_mount_confirmed_by_the_plc_is_audited_as_the_plc(
    client: TestClient, db: Session, world: World
) -> None:
    rid = _planned(db, world)
    _heartbeat(client, world, "idle")
    body = {"recalibration_id": rid, "position": 2}
    for _ in range(2):  # a retried confirmation changes nothing and writes no second entry
        r = client.post("/api/v1/gateway/mount", json=body, headers=world.auth("A"))
        assert r.status_code == 200, r.text
    [entry] = _confirmations(db, rid)
    assert entry.actor_user_id is None and entry.details["by"] == "plc"
    assert entry.details["position"] == 2


def _confirmations(db: Session, rid: int) -> list[AuditEntry]:
    db.expire_all()
    stmt = select(AuditEntry).where(
        AuditEntry.action == "recalibration.confirm_mount", AuditEntry.entity_id == rid
    )
    return list(db.scalars(stmt.order_by(AuditEntry.id)))


def test_idle_before_the_stop_flag_was_set_is_not_stopped(
    client: TestClient, db: Session, world: World
) -> None:
    """A robot idle at an intermission that began before the flag: the PLC has not heard the
    flag and would go back to production."""
    _heartbeat(client, world, "idle")
    rid = _planned(db, world)
    out = _get(client, world, rid)
    assert "has not reported since the stop flag was set" in out["mount_waiting"], out
    assert_problem(_mount(client, world, rid), 409, "path.recalibration_id")
    assert _heartbeat(client, world, "idle")["stop_flag"] is True  # now it has the flag
    assert _mount(client, world, rid).status_code == 200


def test_a_cell_never_heard_from_or_faulted_is_not_stopped(
    client: TestClient, db: Session, world: World
) -> None:
    rid = _planned(db, world)
    body = assert_problem(_mount(client, world, rid), 409)
    assert "no heartbeat from the cell's gateway yet" in body["detail"], body
    _heartbeat(client, world, "fault")
    body = assert_problem(_mount(client, world, rid), 409)
    assert "robot reports a fault" in body["detail"], body


def test_the_stop_flag_cleared_by_hand_or_a_job_on_the_cell_holds_the_mount(
    client: TestClient, db: Session, world: World
) -> None:
    rid = _planned(db, world)
    _heartbeat(client, world, "idle")
    op = world.auth("operator")
    cell = world.cells["A"].id
    assert client.patch(f"/api/v1/cells/{cell}", json={"stop_flag": False}, headers=op).is_success
    body = assert_problem(_mount(client, world, rid), 409)
    assert "the cell's stop flag is off" in body["detail"], body
    assert client.patch(f"/api/v1/cells/{cell}", json={"stop_flag": True}, headers=op).is_success
    _heartbeat(client, world, "idle")
    job = make_job(client, world)  # a hand-made job the robot would move for
    body = assert_problem(_mount(client, world, rid), 409)
    assert f"job {job['id']} (check) is pending on the cell" in body["detail"], body
    r = client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=op)
    assert r.status_code == 200, r.text
    assert _mount(client, world, rid).status_code == 200
