"""The virtual operator (the demo's ``--auto-operator``, its commissioning, and the monitoring
end-to-end tests): over the REST API, mount the device where a recalibration asks and approve
what it proposes, as a person does in the dashboard."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import httpx

from app.demo.console import DemoError, ok

TERMINAL = ("active", "rejected", "failed", "cancelled")


def operate(
    op: httpx.Client,
    recal_id: int,
    *,
    stop: threading.Event | None = None,
    timeout_s: float | None = None,
    every_s: float = 0.25,
    report: Callable[[str], None] = lambda line: None,
) -> dict[str, Any]:
    """Take recalibration ``recal_id`` to its end: confirm each mount asked for, approve once
    it awaits approval. Returns the approval's answer or the recalibration in its final state
    (or as last seen, once ``stop`` is set). An error answer or a server that is down for a
    while is reported and tried again. Past ``timeout_s`` raises :class:`TimeoutError`."""
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    stop = stop or threading.Event()
    r: dict[str, Any] = {}
    while not stop.is_set():
        try:
            r = ok(op.get(f"/api/v1/recalibrations/{recal_id}"))
            if r["state"] == "awaiting_mount":
                ok(op.post(
                    f"/api/v1/recalibrations/{recal_id}/confirm-mount",
                    json={"position": r["current_position"]},
                ))  # fmt: skip
            elif r["state"] == "awaiting_approval":
                v = r.get("validation") or {}
                if v.get("after_max_mm") is not None:
                    report(f"operator: approving recalibration {recal_id} "
                           f"(validated {v['after_max_mm']:.3f} mm max)")  # fmt: skip
                return dict(ok(op.post(f"/api/v1/recalibrations/{recal_id}/approve")))
            elif r["state"] in TERMINAL:
                return r
        except (DemoError, httpx.HTTPError) as exc:
            report(f"operator: recalibration {recal_id}: {exc}")
        if deadline is not None and time.monotonic() > deadline:
            raise TimeoutError(f"recalibration {recal_id} stuck after {timeout_s} s: {r}")
        stop.wait(every_s)
    return r


class Operator:
    """The virtual operator of the demo: a thread per recalibration handed to it."""

    def __init__(
        self, url: str, headers: dict[str, str], stop: threading.Event,
        report: Callable[[str], None],
    ) -> None:  # fmt: skip
        self.url, self.headers, self.stop, self.report = url, headers, stop, report
        self.handled: set[int] = set()
        self.threads: list[threading.Thread] = []

    def take(self, recal_id: int) -> None:
        if recal_id in self.handled:
            return
        self.handled.add(recal_id)
        t = threading.Thread(target=self._operate, args=(recal_id,), daemon=True)
        t.start()
        self.threads.append(t)

    def _operate(self, recal_id: int) -> None:
        with httpx.Client(base_url=self.url, headers=self.headers, timeout=60) as op:
            operate(op, recal_id, stop=self.stop, report=self.report)
