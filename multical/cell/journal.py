"""The cell's local record of readings batches: written before the first post, acknowledged
after the server's answer.

A batch is recorded (key, job, targets, the exact body) before it is posted, so a gateway that
crashed or restarted between the post and the answer posts the *same* body with the *same*
key again: the server stores it once and answers what it stored. With a path the record is
a JSON-lines file (one line per event, flushed and fsynced) that survives a restart;
without one it lives in memory only.
"""

from __future__ import annotations

import json
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass
class BatchRecord:
    """key : the Idempotency-Key; job_id; target_ids : in the body's order; body : the readings
    exactly as posted; acked : the server answered; reading_ids : what it stored."""

    key: str
    job_id: int
    target_ids: list[int]
    body: list[dict[str, Any]]
    acked: bool = False
    reading_ids: list[int] = field(default_factory=list)


class BatchJournal:
    """Batches by key, in order of recording; ``path`` None keeps them in memory."""

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = Path(path) if path is not None else None
        self.batches: dict[str, BatchRecord] = {}
        self._lock = threading.Lock()  # a sender thread acks while the next batch is recorded
        if self.path is not None and self.path.exists():
            self._load(self.path)

    def _load(self, path: Path) -> None:
        for line in path.read_text().splitlines():
            try:
                event = json.loads(line)
            except ValueError:
                continue  # a line torn by a crash mid-write: that batch was never posted
            if event.get("event") == "begin":
                self.batches[event["key"]] = BatchRecord(
                    event["key"], int(event["job_id"]), list(event["target_ids"]), event["body"]
                )
            elif event.get("event") == "ack" and event["key"] in self.batches:
                rec = self.batches[event["key"]]
                rec.acked, rec.reading_ids = True, list(event.get("reading_ids", []))

    def _write(self, event: dict[str, Any]) -> None:
        if self.path is None:
            return
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(event) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def begin(self, key: str, job_id: int, body: list[dict[str, Any]]) -> BatchRecord:
        """Record a batch before its first post (kept as is if the key is known already)."""
        with self._lock:
            if key in self.batches:
                return self.batches[key]
            rec = BatchRecord(key, int(job_id), [int(r["target_id"]) for r in body], body)
            self._write(
                {
                    "event": "begin",
                    "key": key,
                    "job_id": rec.job_id,
                    "target_ids": rec.target_ids,
                    "body": body,
                }
            )
            self.batches[key] = rec
            return rec

    def ack(self, key: str, reading_ids: list[int]) -> None:
        """The server answered this batch (stored now, or replayed)."""
        with self._lock:
            rec = self.batches[key]
            rec.acked, rec.reading_ids = True, list(reading_ids)
            self._write({"event": "ack", "key": key, "reading_ids": rec.reading_ids})

    def pending(self, job_id: int) -> list[BatchRecord]:
        """Batches of job_id recorded but not answered yet: post these again, same key."""
        with self._lock:
            return [b for b in self.batches.values() if b.job_id == job_id and not b.acked]

    def posted_targets(self, job_id: int) -> set[int]:
        """Targets of job_id whose batch the server answered."""
        with self._lock:
            return {
                t
                for b in self.batches.values()
                if b.job_id == job_id and b.acked
                for t in b.target_ids
            }
