"""An API token's scope: ``api_tokens.scope``, "full" (all its user may call) or
"programming" (only what an offline-programming system needs: app.deps). Tokens stored
before are "full", as they acted until now (the server default).

Revision ID: 0012
Revises: 0011
Create Date: 2026-12-25 07:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0012"
down_revision: str | None = "0011"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("api_tokens") as batch:
        batch.add_column(
            sa.Column("scope", sa.String(length=16), server_default="full", nullable=False)
        )
        batch.create_check_constraint(
            op.f("ck_api_tokens_scope"), "scope IN ('full', 'programming')"
        )


def downgrade() -> None:
    with op.batch_alter_table("api_tokens") as batch:
        batch.drop_constraint(op.f("ck_api_tokens_scope"), type_="check")
        batch.drop_column("scope")
