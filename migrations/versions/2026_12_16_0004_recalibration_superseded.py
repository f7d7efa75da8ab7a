"""recalibrations: the ``superseded`` state (an approved recalibration whose version is no
longer the robot's active one), and the admin's override reason for approving a failed
candidate. Rows that say ``active`` while their version is not active become ``superseded``.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-16 20:55:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# frozen here, not imported from app.models: a migration must not change when the models do
OLD_STATES = (
    "planning",
    "awaiting_mount",
    "measuring",
    "solving",
    "validating",
    "awaiting_approval",
    "active",
    "rejected",
    "failed",
    "cancelled",
)
NEW_STATES = (*OLD_STATES[:7], "superseded", *OLD_STATES[7:])


def _state_check(states: Sequence[str]) -> str:
    return "state IN (" + ", ".join(f"'{s}'" for s in states) + ")"


def upgrade() -> None:
    with op.batch_alter_table("recalibrations") as batch:
        batch.drop_constraint(op.f("ck_recalibrations_state"), type_="check")
        batch.create_check_constraint(op.f("ck_recalibrations_state"), _state_check(NEW_STATES))
        batch.add_column(sa.Column("override_reason", sa.String(length=1000), nullable=True))
    op.execute(
        "UPDATE recalibrations SET state = 'superseded' WHERE state = 'active' AND "
        "(candidate_version_id IS NULL OR candidate_version_id NOT IN "
        "(SELECT id FROM parameter_versions WHERE status = 'active'))"
    )


def downgrade() -> None:
    op.execute("UPDATE recalibrations SET state = 'active' WHERE state = 'superseded'")
    with op.batch_alter_table("recalibrations") as batch:
        batch.drop_column("override_reason")
        batch.drop_constraint(op.f("ck_recalibrations_state"), type_="check")
        batch.create_check_constraint(op.f("ck_recalibrations_state"), _state_check(OLD_STATES))
