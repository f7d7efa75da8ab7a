"""A compensated program's joint-change limit: ``compensated_programs.max_joint_change_deg``,
the largest change of a joint a compensated target was allowed (deg; docs/compensation.md).
NULL: the library's default (5 deg), as every program stored before had; a larger value is an
audited override, and a recompensation keeps it.

Revision ID: 0014
Revises: 0013
Create Date: 2026-12-25 13:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0014"
down_revision: str | None = "0013"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("compensated_programs") as batch:
        batch.add_column(sa.Column("max_joint_change_deg", sa.Double(), nullable=True))
        batch.create_check_constraint(
            op.f("ck_compensated_programs_max_joint_change_deg"),
            "max_joint_change_deg IS NULL OR "
            "(max_joint_change_deg > 0 AND max_joint_change_deg <= 360)",
        )


def downgrade() -> None:
    with op.batch_alter_table("compensated_programs") as batch:
        batch.drop_constraint(op.f("ck_compensated_programs_max_joint_change_deg"), type_="check")
        batch.drop_column("max_joint_change_deg")
