"""Target paths: job_targets.via_joints_deg and approach_joints_deg (how the robot reaches a
target: the joint waypoints around the device and the retreat point it approaches from,
docs/gateway.md "Moving to a target"), and check_sets.paths (the same per check target).
NULL for the rows stored before (no path known: the gateway offers none).

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17 03:30:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

# frozen here, not imported from app.models: a migration must not change when the models do
JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("job_targets") as batch:
        batch.add_column(sa.Column("via_joints_deg", JSON, nullable=True))
        batch.add_column(sa.Column("approach_joints_deg", JSON, nullable=True))
    with op.batch_alter_table("check_sets") as batch:
        batch.add_column(sa.Column("paths", JSON, nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("check_sets") as batch:
        batch.drop_column("paths")
    with op.batch_alter_table("job_targets") as batch:
        batch.drop_column("approach_joints_deg")
        batch.drop_column("via_joints_deg")
