"""The filters and paging of the dashboard's lists, parsed from a page's query string. A value
that does not parse is ignored (the list shows unfiltered), never a 500."""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping
from dataclasses import asdict, dataclass

PAGE_SIZE = 50
ALARM_STATES = ("open", "raised", "acknowledged", "cleared", "all")


def _int(v: str | None) -> int | None:
    try:
        return int(v) if v else None
    except ValueError:
        return None


def _date(v: str | None) -> dt.date | None:
    try:
        return dt.date.fromisoformat(v) if v else None
    except ValueError:
        return None


def day_start(d: dt.date) -> dt.datetime:
    """The start of a day, UTC (the filter's dates are UTC days: the page says so)."""
    return dt.datetime(d.year, d.month, d.day, tzinfo=dt.UTC)


@dataclass(frozen=True)
class ListQuery:
    """What every list takes: a cell, a kind, a day range (UTC, inclusive), and the offset."""

    cell_id: int | None = None
    kind: str | None = None
    since: dt.date | None = None
    until: dt.date | None = None
    offset: int = 0

    @classmethod
    def fields(cls, q: Mapping[str, str]) -> dict[str, object]:
        return {
            "cell_id": _int(q.get("cell_id")),
            "kind": q.get("kind") or None,
            "since": _date(q.get("since")),
            "until": _date(q.get("until")),
            "offset": max(_int(q.get("offset")) or 0, 0),
        }

    def params(self) -> dict[str, object]:
        """As query parameters (for links that keep the filter)."""
        return {
            k: (v.isoformat() if isinstance(v, dt.date) else v) for k, v in asdict(self).items()
        }

    @property
    def window(self) -> tuple[dt.datetime | None, dt.datetime | None]:
        lo = day_start(self.since) if self.since else None
        hi = day_start(self.until) + dt.timedelta(days=1) if self.until else None
        return lo, hi


@dataclass(frozen=True)
class AlarmQuery(ListQuery):
    state: str = "open"

    @classmethod
    def parse(cls, q: Mapping[str, str]) -> AlarmQuery:
        state = q.get("state") or "open"
        return cls(**cls.fields(q), state=state if state in ALARM_STATES else "open")  # type: ignore[arg-type]


@dataclass(frozen=True)
class JobQuery(ListQuery):
    """Jobs: routine checks (kind ``check`` with a check set) are left out unless asked for."""

    state: str | None = None
    routine: bool = False

    @classmethod
    def parse(cls, q: Mapping[str, str]) -> JobQuery:
        return cls(**cls.fields(q), state=q.get("state") or None,  # type: ignore[arg-type]
                   routine=q.get("routine") == "1")  # fmt: skip


@dataclass(frozen=True)
class SessionQuery(ListQuery):
    @classmethod
    def parse(cls, q: Mapping[str, str]) -> SessionQuery:
        return cls(**cls.fields(q))  # type: ignore[arg-type]
