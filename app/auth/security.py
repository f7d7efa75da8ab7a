"""Password hashing (argon2id via argon2-cffi) and random tokens stored as SHA-256.

Tokens carry a kind prefix so one lookup finds the right table: ``mco_`` an operator's API
token, ``mcg_`` a cell's gateway token, ``mcs_`` a browser session.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

API_PREFIX = "mco_"
GATEWAY_PREFIX = "mcg_"
SESSION_PREFIX = "mcs_"

# argon2id at argon2-cffi's defaults (RFC 9106's second recommendation: 64 MiB, 3 passes, 4
# lanes; ~0.4 s of CPU a hash on this machine). The test suite alone lowers the cost
# (tests/conftest.py sets MULTICAL_PASSWORD_HASH=test-weak: 1 MiB, 1 pass) - most service
# tests create three users and the defaults cost more than half their CPU. A hash carries its
# own parameters, so verification is the same code either way. A production service
# (MULTICAL_ENVIRONMENT=production) ignores the weak profile and hashes at full cost.
WEAK_HASH_PROFILE = "test-weak"
HASH_PROFILE = os.environ.get("MULTICAL_PASSWORD_HASH", "argon2id")
if HASH_PROFILE not in ("argon2id", WEAK_HASH_PROFILE):
    raise RuntimeError(
        f"MULTICAL_PASSWORD_HASH={HASH_PROFILE!r}: use 'argon2id' (the default) or unset it"
    )
_weak = HASH_PROFILE == WEAK_HASH_PROFILE and os.environ.get("MULTICAL_ENVIRONMENT") != "production"
_hasher = (
    PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1) if _weak else PasswordHasher()
)
# verified against when the user does not exist, so timing does not tell which usernames exist
_DUMMY_HASH = _hasher.hash("not-a-real-password")


def hash_password(password: str) -> str:
    return _hasher.hash(password)


def verify_password(password_hash: str | None, password: str) -> bool:
    try:
        return _hasher.verify(password_hash or _DUMMY_HASH, password) and password_hash is not None
    except (VerifyMismatchError, VerificationError, InvalidHashError):
        return False


def new_token(prefix: str) -> str:
    return prefix + secrets.token_urlsafe(32)


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def display_prefix(token: str) -> str:
    """What lists show of a token: its kind and first characters, never the secret."""
    return token[:10]


def same(a: str, b: str) -> bool:
    return hmac.compare_digest(a.encode(), b.encode())
