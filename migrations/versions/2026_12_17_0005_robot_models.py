"""robot_models: stored, versioned robot descriptions (multical.robot/1 documents from a
preset, a robot file or a URDF), and robots.robot_model_id, the description a robot's
kinematics come from (NULL for the robots stored before: their rows and limits, as then).

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17 00:30:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

# frozen here, not imported from app.models: a migration must not change when the models do
JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "robot_models",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=100), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("description", JSON, nullable=False),
        sa.Column("source_kind", sa.String(length=16), nullable=False),
        sa.Column("source_text", sa.Text(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint(
            "source_kind IN ('preset', 'robot_file', 'urdf')",
            name=op.f("ck_robot_models_source_kind"),
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_robot_models")),
        sa.UniqueConstraint("name", "version", name=op.f("uq_robot_models_name_version")),
    )
    with op.batch_alter_table("robots") as batch:
        batch.add_column(sa.Column("robot_model_id", sa.Integer(), nullable=True))
        batch.create_foreign_key(
            op.f("fk_robots_robot_model_id_robot_models"),
            "robot_models",
            ["robot_model_id"],
            ["id"],
            ondelete="RESTRICT",
        )
        batch.create_index(batch.f("ix_robots_robot_model_id"), ["robot_model_id"], unique=False)


def downgrade() -> None:
    with op.batch_alter_table("robots") as batch:
        batch.drop_index(batch.f("ix_robots_robot_model_id"))
        batch.drop_constraint(op.f("fk_robots_robot_model_id_robot_models"), type_="foreignkey")
        batch.drop_column("robot_model_id")
    op.drop_table("robot_models")
