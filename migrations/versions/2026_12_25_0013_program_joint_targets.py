"""A compensated program's joint-target mode: ``compensated_programs.joint_targets``,
"as-taught" (joint targets kept byte for byte) or "nominal" (read as the nominal model's and
compensated; docs/compensation.md). Programs stored before were compensated as-taught (the
server default), so a recompensation keeps them so.

Revision ID: 0013
Revises: 0012
Create Date: 2026-12-25 08:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0013"
down_revision: str | None = "0012"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    with op.batch_alter_table("compensated_programs") as batch:
        batch.add_column(
            sa.Column(
                "joint_targets", sa.String(length=16), server_default="as-taught", nullable=False
            )
        )
        batch.create_check_constraint(
            op.f("ck_compensated_programs_joint_targets"),
            "joint_targets IN ('as-taught', 'nominal')",
        )


def downgrade() -> None:
    with op.batch_alter_table("compensated_programs") as batch:
        batch.drop_constraint(op.f("ck_compensated_programs_joint_targets"), type_="check")
        batch.drop_column("joint_targets")
