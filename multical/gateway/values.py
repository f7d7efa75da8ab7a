"""What the PLC's nodes hold, checked before the bridge uses it.

A PLC program can put anything in a node: an array where a scalar belongs, a string where a
DateTime does, NaN. Each check here raises :class:`BadValue` naming the node, its ``[nodes]``
key and what it holds; the bridge fails that target (or, for the clock, reports the skew as
unknown), it does not stop.
"""

from __future__ import annotations

import datetime as dt
import math
from typing import Any


class BadValue(ValueError):
    """A node holds what its signal cannot be; the message names the node and the key."""


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def number(value: Any, node: str, key: str) -> float:
    """A finite scalar number (an int or a float, not a bool, not an array)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise BadValue(f"{node} (nodes.{key}) holds {_shown(value)}, not a number")
    v = float(value)
    if not math.isfinite(v):
        raise BadValue(f"{node} (nodes.{key}) holds {v}, not a finite number")
    return v


def integer(value: Any, node: str, key: str) -> int:
    """A scalar integer (not a bool, not an array)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise BadValue(f"{node} (nodes.{key}) holds {_shown(value)}, not an integer")
    return int(value)


def datetime(value: Any, node: str, key: str) -> dt.datetime:
    """A DateTime, made aware (UTC when the PLC sends it naive, as OPC UA DateTimes are)."""
    if not isinstance(value, dt.datetime):
        raise BadValue(f"{node} (nodes.{key}) holds {_shown(value)}, not a DateTime")
    return value if value.tzinfo is not None else value.replace(tzinfo=dt.UTC)
