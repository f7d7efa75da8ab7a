"""Errors of robot descriptions (URDF, DH tables, robot files): one line naming the joint,
the column or the field, and the fix. ValueErrors, so that ``multical.robots`` stands alone
(the measurement package, whose errors the CLI also reports, imports the robots)."""

from __future__ import annotations


class RobotError(ValueError):
    """A robot description that cannot be used. ``field`` is where (may be empty)."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.reason = message


class URDFError(RobotError):
    """A URDF MultiCal cannot represent; the message names the joint or link and the fix."""

    def __init__(self, message: str) -> None:
        super().__init__("", message)


class DHError(RobotError):
    """A DH table that cannot be read; the message names the row and column."""

    def __init__(self, message: str) -> None:
        super().__init__("", message)


class RobotFileError(RobotError):
    """A robot file that does not validate; the message names the field and the fix."""
