"""Credentials never reach a log: every record of every logger, at every level, is scrubbed
as it is made (a log-record factory, so records of uvicorn, websockets, httpx, SQLAlchemy and
ours alike, whatever handler prints them).

Scrubbed: API, gateway and session tokens (``mco_``, ``mcg_``, ``mcs_`` + secret), any
``Bearer`` credential, the session and CSRF cookies' values, the values of header lines
``authorization``, ``cookie``, ``set-cookie``, ``x-csrf-token`` (websockets logs the
handshake's headers so at debug), and ``password`` / ``csrf_token`` fields in text or JSON.
The record keeps its structure (uvicorn's access formatter reads ``args``) unless only the
whole message shows a secret, then the message is stored formatted and scrubbed.
"""

from __future__ import annotations

import logging
import re
from typing import Any

MASK = "[redacted]"
_SECRET_HEADERS = r"(?:proxy-)?authorization|cookie|set-cookie|x-csrf-token|x-api-key"
_RULES: list[tuple[re.Pattern[str], str]] = [
    # a header line: "< authorization: Bearer ...", "cookie: a=b; c=d"
    (re.compile(rf"(?im)^(\W*(?:{_SECRET_HEADERS})\s*:\s*)\S.*$"), rf"\g<1>{MASK}"),
    # a header as a tuple: ('cookie', '...') or (b'authorization', b'...')
    (
        re.compile(rf"(?i)(b?['\"](?:{_SECRET_HEADERS})['\"]\s*,\s*b?)('[^']*'|\"[^\"]*\")"),
        rf"\g<1>'{MASK}'",
    ),
    (re.compile(r"\b(mc[osg]_)[A-Za-z0-9_\-]+"), rf"\g<1>{MASK}"),
    (re.compile(r"(?i)\b(bearer|basic)\s+[^\s\"',;]+"), rf"\g<1> {MASK}"),
    (re.compile(r"(?i)\b(multical_session|multical_csrf)=[^;\s\"',]+"), rf"\g<1>={MASK}"),
    (
        re.compile(
            r"(?i)([\"']?\b(?:password|csrf_token|x-csrf-token)[\"']?\s*[:=]\s*)"
            r"(\"[^\"]*\"|'[^']*'|[^\s,;}]+)"
        ),
        rf'\g<1>"{MASK}"',
    ),
]


def scrub(text: str) -> str:
    for pattern, replacement in _RULES:
        text = pattern.sub(replacement, text)
    return text


def _scrub_arg(value: Any) -> Any:
    return scrub(value) if isinstance(value, str) else value


def scrub_record(record: logging.LogRecord) -> logging.LogRecord:
    try:
        message = record.getMessage()
    except Exception:  # a malformed call: logging reports it; leave it to do so
        return record
    if scrub(message) != message:
        _scrub_message(record, message)
    if record.exc_info and not record.exc_text:
        record.exc_text = scrub(logging.Formatter().formatException(record.exc_info))
    if record.stack_info:
        record.stack_info = scrub(record.stack_info)
    return record


def _scrub_message(record: logging.LogRecord, message: str) -> None:
    """Scrub the arguments (keeping the record's structure) if that is enough, else store
    the formatted message scrubbed, without arguments."""
    original = record.args
    if isinstance(record.args, tuple):
        record.args = tuple(_scrub_arg(a) for a in record.args)
    elif isinstance(record.args, dict):
        record.args = {k: _scrub_arg(v) for k, v in record.args.items()}
    try:
        again = record.getMessage()
    except Exception:
        again = message
    if again == message or scrub(again) != again:
        record.args = original
        record.msg, record.args = scrub(message), ()


def install() -> None:
    """Scrub every record made in this process from now on (idempotent)."""
    previous = logging.getLogRecordFactory()
    if getattr(previous, "multical_redacts", False):
        return

    def factory(*args: Any, **kwargs: Any) -> logging.LogRecord:
        return scrub_record(previous(*args, **kwargs))

    factory.multical_redacts = True  # type: ignore[attr-defined]
    logging.setLogRecordFactory(factory)
