"""The password policy: at least 8 characters, and not guessable.

Strength is zxcvbn's estimate (Dropbox's algorithm, Python port; its frequency lists of
common passwords, names and words ship inside the package, nothing is downloaded): a
password must reach score 3 of 4 ("safely unguessable: moderate protection from an offline
slow-hash attack"). The username and the product's name count as known words, so
``alice2026`` for alice is refused like ``password`` and ``12345678`` are.
"""

from __future__ import annotations

from zxcvbn import zxcvbn

from app.errors import ProblemError

MIN_LENGTH = 8
MIN_SCORE = 3
_CHECKED_CHARS = 72  # zxcvbn's own limit (and its cost grows with the length)
_CONTEXT = ["multical", "calibration", "robot"]


def problem(password: str, username: str) -> str | None:
    """Why this password is refused for this user, or None."""
    if len(password) < MIN_LENGTH:
        return f"use at least {MIN_LENGTH} characters"
    found = zxcvbn(password[:_CHECKED_CHARS], user_inputs=[username, *_CONTEXT])
    if found["score"] >= MIN_SCORE:
        return None
    feedback = found["feedback"]
    hints = " ".join(s for s in [feedback.get("warning") or "", *feedback["suggestions"]] if s)
    return f"too easy to guess (strength {found['score']} of 4, needs {MIN_SCORE}). " + (
        hints or "Use a few uncommon words, or a longer random one."
    )


def require_strong(password: str, username: str, field: str = "body.password") -> None:
    """422 naming the field when the password is refused."""
    why = problem(password, username)
    if why is not None:
        raise ProblemError(422, why, field=field)
