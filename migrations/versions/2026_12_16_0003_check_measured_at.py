"""check_results.measured_at: when the cell measured the check (its last reading's
measured_at, on the plant's clock), the time trends, forecasts and check lists use

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16 21:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("check_results") as batch:
        batch.add_column(sa.Column("measured_at", sa.DateTime(timezone=True), nullable=True))
    op.execute("UPDATE check_results SET measured_at = evaluated_at WHERE measured_at IS NULL")
    with op.batch_alter_table("check_results") as batch:
        batch.alter_column("measured_at", existing_type=sa.DateTime(timezone=True), nullable=False)
    op.create_index(
        "ix_check_results_robot_id_measured_at", "check_results", ["robot_id", "measured_at"]
    )


def downgrade() -> None:
    op.drop_index("ix_check_results_robot_id_measured_at", table_name="check_results")
    with op.batch_alter_table("check_results") as batch:
        batch.drop_column("measured_at")
