"""The virtual operator (the demo's ``--auto-operator``, its commissioning, and the monitoring
end-to-end tests): over the REST API, what a careful person does in the dashboard.

- **Mount**: confirm the mount at the position the recalibration asks for, once per step,
  once the cell is stopped for it (``mount_waiting`` empty).
- **Decide on the verdict**: read the candidate's ``verdict`` (the approval gate, against the
  robot's warning level). Approve a candidate that passed, once: a refusal is never retried.
  Reject one that failed, with its numbers as the reason, and **measure again**: a new
  recalibration of the robot, as the job page's "Measure again" button does (reject, then
  ``POST /api/v1/recalibrations``). A recalibration that failed on its own (a task or the
  gateway) is measured again too. No override: that is an admin's written decision.
- At most ``attempts`` recalibrations in a row; past that the last one is left as it ended
  (rejected or failed) and returned, for a person to look at.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import Any

import httpx

from app.demo.console import DemoError, ok

TERMINAL = ("active", "superseded", "rejected", "failed", "cancelled")
APPROVED = ("active", "superseded")


class Refused(Exception):
    """The service answered an action with an error (4xx): its sentence, never retried."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(f"{status}: {detail}")
        self.status, self.detail = status, detail


def _act(op: httpx.Client, path: str, body: dict[str, Any] | None = None) -> dict[str, Any]:
    """POST an action. A 4xx is the service's decision (:class:`Refused`); a 5xx or a server
    that is down is :class:`DemoError` / :class:`httpx.HTTPError` (try again later)."""
    r = op.post(path) if body is None else op.post(path, json=body)
    if 400 <= r.status_code < 500:
        try:
            detail = str(r.json().get("detail", r.text))
        except ValueError:
            detail = r.text
        raise Refused(r.status_code, detail[:500])
    return dict(ok(r))


def verdict_line(r: dict[str, Any]) -> str:
    """The candidate's verdict in one line (the gate's own summary when it has one)."""
    v = r.get("verdict") or {}
    if v.get("summary"):
        return str(v["summary"])
    return "no verdict (the validation has not run)"


def operate(
    op: httpx.Client,
    recal_id: int,
    *,
    stop: threading.Event | None = None,
    timeout_s: float | None = None,
    every_s: float = 0.25,
    report: Callable[[str], None] = lambda line: None,
    attempts: int = 1,
    on_new: Callable[[int, int], None] | None = None,
    guard: AbstractContextManager[Any] | None = None,
) -> dict[str, Any]:
    """Take recalibration ``recal_id`` to its end as a careful operator: confirm each mount
    asked for; once it awaits approval, approve it if its verdict passed, else reject it with
    the verdict as the reason. With ``attempts`` > 1 a rejected or failed recalibration is
    measured again (a new recalibration of the robot, or the one already open for it), up to
    ``attempts`` recalibrations in all; ``on_new(old_id, new_id)`` is called for each, inside
    ``guard`` with the request that made it (so a caller that hands out recalibrations in
    another thread sees it registered before it can take it). Returns the last recalibration
    in its final state (or as last seen, once ``stop`` is set). A server that is down for a
    while is reported and tried again; an action the service refuses is not repeated. Past
    ``timeout_s`` raises :class:`TimeoutError`."""
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    stop = stop or threading.Event()
    r: dict[str, Any] = {}
    tried = 1
    guard = guard or contextlib.nullcontext()
    # the actions done, by what they answered (recalibration, state, step, updated_at): each
    # is sent once; a refusal (4xx) is not repeated, only an answer lost on the way is
    done: set[tuple[Any, ...]] = set()
    refused: set[int] = set()  # recalibrations whose approval the gate refused
    while not stop.is_set():
        action: tuple[Any, ...] | None = None
        try:
            r = ok(op.get(f"/api/v1/recalibrations/{recal_id}"))
            state = r["state"]
            # a mount waits until the cell is stopped for it (mount_waiting says why)
            seen = (recal_id, state, r["step"], r["updated_at"], r.get("mount_waiting"))
            if state == "awaiting_mount" and not r.get("mount_waiting") and seen not in done:
                done.add(action := seen)
                _act(op, f"/api/v1/recalibrations/{recal_id}/confirm-mount",
                     {"position": r["current_position"]})  # fmt: skip
            elif state == "awaiting_approval" and seen not in done:
                done.add(action := seen)
                r = _decide(op, r, report, refused)
            elif state in TERMINAL:
                if state in APPROVED or state == "cancelled" or tried >= attempts:
                    return r
                try:
                    with guard:
                        new_id = _measure_again(op, r, report)
                        if on_new is not None:
                            on_new(recal_id, new_id)
                except Refused as exc:  # the service will not plan one: a person decides
                    report(f"operator: recalibration {recal_id}: no new measurement: {exc}")
                    return r
                recal_id, tried = new_id, tried + 1
                continue
        except Refused as exc:
            # the recalibration moved on meanwhile (or a person acted): read it again
            report(f"operator: recalibration {recal_id}: refused {exc}")
        except (DemoError, httpx.HTTPError) as exc:
            report(f"operator: recalibration {recal_id}: {exc}")
            if action is not None:  # the answer was lost: the service may not have done it
                done.discard(action)
        if deadline is not None and time.monotonic() > deadline:
            raise TimeoutError(f"recalibration {recal_id} stuck after {timeout_s} s: {r}")
        stop.wait(every_s)
    return r


def _decide(
    op: httpx.Client, r: dict[str, Any], report: Callable[[str], None], refused: set[int]
) -> dict[str, Any]:
    """Approve a candidate whose verdict passed (once: never after a refusal); reject one that
    failed, or that the gate refused, with the numbers as the reason."""
    rid = r["id"]
    base = f"/api/v1/recalibrations/{rid}"
    v = r.get("verdict") or {}
    if rid in refused:
        reason = "the approval was refused; measuring again"
    elif v.get("passed"):
        report(f"operator: approving recalibration {rid}: {verdict_line(r)}")
        try:
            return _act(op, f"{base}/approve")
        except Refused as exc:
            refused.add(rid)
            reason = f"the approval was refused: {exc.detail}"
    else:
        reason = f"validation failed, measuring again: {verdict_line(r)}"
    report(f"operator: rejecting recalibration {rid}: {reason}")
    return _act(op, f"{base}/reject", {"reason": reason[:1000]})


def _measure_again(op: httpx.Client, r: dict[str, Any], report: Callable[[str], None]) -> int:
    """A new recalibration of the robot (the job page's "Measure again"); if one is open
    already (an alarm proposed it meanwhile), that one."""
    try:
        new = _act(op, "/api/v1/recalibrations", {
            "robot_id": r["robot_id"], "n_configurations": r["n_configurations"],
        })  # fmt: skip
    except Refused as exc:
        if exc.status != 409:
            raise
        page = ok(op.get("/api/v1/recalibrations", params={"robot_id": r["robot_id"]}))
        open_now = [x for x in page["items"] if x["state"] not in TERMINAL]
        if not open_now:
            raise
        new = open_now[0]
    report(f"operator: recalibration {r['id']} {r['state']}; measuring again: "
           f"recalibration {new['id']}")  # fmt: skip
    return int(new["id"])


class Operator:
    """The virtual operator of the demo: a thread per recalibration handed to it, measuring
    again (up to ``attempts`` recalibrations) when a candidate fails its validation."""

    def __init__(
        self, url: str, headers: dict[str, str], stop: threading.Event,
        report: Callable[[str], None], attempts: int = 3,
    ) -> None:  # fmt: skip
        self.url, self.headers, self.stop, self.report = url, headers, stop, report
        self.attempts = attempts
        self.handled: set[int] = set()
        self.again: dict[int, int] = {}  # a recalibration measured again -> the one it replaced
        self.threads: list[threading.Thread] = []
        self._lock = threading.RLock()  # take(), and a measure-again with its registration

    def take(self, recal_id: int) -> None:
        with self._lock:
            if recal_id in self.handled:
                return
            self.handled.add(recal_id)
        t = threading.Thread(target=self._operate, args=(recal_id,), daemon=True)
        t.start()
        self.threads.append(t)

    def origin(self, recal_id: int) -> int:
        """The first recalibration of the chain ``recal_id`` was measured again for."""
        with self._lock:
            while recal_id in self.again:
                recal_id = self.again[recal_id]
        return recal_id

    def _new(self, old_id: int, new_id: int) -> None:
        with self._lock:
            self.handled.add(new_id)
            self.again[new_id] = old_id

    def _operate(self, recal_id: int) -> None:
        with httpx.Client(base_url=self.url, headers=self.headers, timeout=60) as op:
            operate(op, recal_id, stop=self.stop, report=self.report,
                    attempts=self.attempts, on_new=self._new, guard=self._lock)  # fmt: skip
