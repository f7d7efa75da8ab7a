"""The operator's next step in plain words, from a recalibration's state (the first render;
the page then follows the API's ``next_action`` by polling)."""

from __future__ import annotations

from typing import Any

from app.models import Recalibration

FINAL = ("active", "rejected", "failed", "cancelled")


def current_position(rec: Recalibration) -> int | None:
    order = list(rec.position_order or [])
    return int(order[rec.step]) if rec.step < len(order) else None


def progress(rec: Recalibration) -> dict[str, Any]:
    order = list(rec.position_order or [])
    return {"positions_done": min(rec.step, len(order)), "positions_total": len(order)}


def next_step(rec: Recalibration) -> str:
    pos = current_position(rec)
    return {
        "planning": "Planning the configurations; wait a moment.",
        "awaiting_mount": f"Mount the device at position {pos}, then press Continue.",
        "measuring": f"The robot is measuring at position {pos}; keep the cell clear.",
        "solving": "Identifying the new parameters; wait a moment.",
        "validating": "Validating the new parameters; wait a moment.",
        "awaiting_approval": "Review the before/after statistics, then approve or reject.",
        "active": "Done: the new parameter version is active.",
        "rejected": "Rejected: the previous parameters stay active.",
        "failed": f"Failed: {rec.reason or 'see the log'}.",
        "cancelled": f"Cancelled: {rec.reason or ''}".rstrip(": ") + ".",
    }.get(rec.state, rec.state)
