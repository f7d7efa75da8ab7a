"""Users, logins and tokens on the wire. Token secrets appear once, in the create answer."""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import Field

from app.schemas import ORM, Name, Strict

Role = Literal["viewer", "operator", "admin"]
Scope = Literal["full", "programming"]


class LoginIn(Strict):
    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=1024)


class UserOut(ORM):
    id: int
    username: str
    role: Role
    is_active: bool
    created_at: dt.datetime


class LoginOut(Strict):
    user: UserOut
    csrf_token: str = Field(description="send as X-CSRF-Token on cookie-authenticated writes")
    expires_at: dt.datetime


class UserCreate(Strict):
    username: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")
    password: str = Field(min_length=8, max_length=1024)
    role: Role = "viewer"


class UserUpdate(Strict):
    role: Role | None = None
    is_active: bool | None = None
    password: str | None = Field(
        None, min_length=8, max_length=1024, description="ends the user's login sessions"
    )
    revoke_api_tokens: bool = Field(
        False, description="also revoke every API token of the user (a suspected compromise)"
    )


class TokenCreate(Strict):
    name: Name
    expires_in_s: int | None = Field(
        None, gt=0, le=100 * 366 * 86400, description="lifetime; none: until revoked"
    )
    scope: Scope = Field(
        "full",
        description="full: all you may call; programming (operators and admins): only "
        "compensation, the programs routes and the robot reads, for an offline-programming "
        "system (docs/authorization.md)",
    )


class ApiTokenOut(ORM):
    id: int
    user_id: int
    name: str
    prefix: str
    scope: Scope
    created_at: dt.datetime
    expires_at: dt.datetime | None
    revoked_at: dt.datetime | None
    last_used_at: dt.datetime | None


class ApiTokenCreated(ApiTokenOut):
    token: str = Field(description="the secret; shown only now")


class GatewayTokenCreate(Strict):
    name: Name = "gateway"


class GatewayTokenOut(ORM):
    id: int
    cell_id: int
    name: str
    prefix: str
    created_at: dt.datetime
    revoked_at: dt.datetime | None
    last_used_at: dt.datetime | None


class GatewayTokenCreated(GatewayTokenOut):
    token: str = Field(description="the secret; shown only now")
