"""cells: ids never given again on SQLite (AUTOINCREMENT). Without it SQLite gives a new
row the largest id + 1, so the cell made after the newest one was deleted got its id, and
whatever still named the old cell by id (a gateway token's cached lookup) named the new one.
PostgreSQL's sequences never give an id twice: nothing changes there.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-24 00:07:00
"""

from collections.abc import Sequence

from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def _recreate(autoincrement: bool) -> None:
    """SQLite cannot ALTER a table to AUTOINCREMENT: the table is copied (batch mode, with
    foreign keys off for the migration: migrations/env.py), its rows, ids and constraints
    kept; the copy's sqlite_sequence starts at the largest id kept."""
    if op.get_bind().dialect.name != "sqlite":
        return
    with op.batch_alter_table(
        "cells", recreate="always", table_kwargs={"sqlite_autoincrement": autoincrement}
    ):
        pass


def upgrade() -> None:
    _recreate(True)


def downgrade() -> None:
    _recreate(False)
