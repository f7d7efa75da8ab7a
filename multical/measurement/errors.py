"""Input errors that name the offending field and the fix."""

from __future__ import annotations


class InputError(ValueError):
    """Bad user input. ``field`` is a JSON-path-like location (``measurements[12].joints_deg``)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.reason = message


class SessionError(InputError):
    """A ``multical.session/1`` document that cannot be used; the message says where and why."""
