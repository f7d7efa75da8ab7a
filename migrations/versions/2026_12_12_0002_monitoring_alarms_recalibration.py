"""monitoring, alarms and the recalibration workflow: check sets and results, hysteresis
states, alarm comments, webhook notifications, recalibrations; one reading per job target

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-12 07:06:59.275398
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

# frozen here, not imported from app.models: a migration must not change when the models do
JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "check_sets",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("parameter_version_id", sa.Integer(), nullable=False),
        sa.Column("position", sa.Integer(), nullable=False),
        sa.Column("targets_deg", JSON, nullable=False),
        sa.Column("baseline", JSON, nullable=True),
        sa.Column("baseline_job_id", sa.Integer(), nullable=True),
        sa.Column("o3_mm", sa.Double(), nullable=True),
        sa.Column("is_current", sa.Boolean(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["parameter_version_id"],
            ["parameter_versions.id"],
            name=op.f("fk_check_sets_parameter_version_id_parameter_versions"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_check_sets_robot_id_robots"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_check_sets")),
    )
    with op.batch_alter_table("check_sets", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_check_sets_robot_id"), ["robot_id"], unique=False)
        batch_op.create_index(
            "uq_check_sets_current_robot_id",
            ["robot_id"],
            unique=True,
            sqlite_where=sa.text("is_current"),
            postgresql_where=sa.text("is_current"),
        )

    op.create_table(
        "check_results",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("cell_id", sa.Integer(), nullable=False),
        sa.Column("job_id", sa.Integer(), nullable=False),
        sa.Column("check_set_id", sa.Integer(), nullable=False),
        sa.Column("is_baseline", sa.Boolean(), nullable=False),
        sa.Column("robot_drift_mm", sa.Double(), nullable=True),
        sa.Column("device_offset_mm", sa.Double(), nullable=True),
        sa.Column("tcp_error_max_mm", sa.Double(), nullable=True),
        sa.Column("spread_mm", sa.Double(), nullable=True),
        sa.Column("cause", sa.String(length=16), nullable=False),
        sa.Column("robot_level", sa.String(length=16), nullable=False),
        sa.Column("device_level", sa.String(length=16), nullable=False),
        sa.Column("evaluation", JSON, nullable=False),
        sa.Column("evaluated_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["cell_id"],
            ["cells.id"],
            name=op.f("fk_check_results_cell_id_cells"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["check_set_id"],
            ["check_sets.id"],
            name=op.f("fk_check_results_check_set_id_check_sets"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["job_id"], ["jobs.id"], name=op.f("fk_check_results_job_id_jobs"), ondelete="CASCADE"
        ),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_check_results_robot_id_robots"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_check_results")),
        sa.UniqueConstraint("job_id", name=op.f("uq_check_results_job_id")),
    )
    with op.batch_alter_table("check_results", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_check_results_cell_id"), ["cell_id"], unique=False)
        batch_op.create_index(
            "ix_check_results_robot_id_evaluated_at", ["robot_id", "evaluated_at"], unique=False
        )

    op.create_table(
        "recalibrations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("cell_id", sa.Integer(), nullable=False),
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("state", sa.String(length=32), nullable=False),
        sa.Column("n_configurations", sa.Integer(), nullable=False),
        sa.Column("plan", JSON, nullable=True),
        sa.Column("position_order", JSON, nullable=False),
        sa.Column("step", sa.Integer(), nullable=False),
        sa.Column("session_id", sa.Integer(), nullable=True),
        sa.Column("candidate_version_id", sa.Integer(), nullable=True),
        sa.Column("previous_version_id", sa.Integer(), nullable=True),
        sa.Column("validation", JSON, nullable=True),
        sa.Column("alarm_id", sa.Integer(), nullable=True),
        sa.Column("reason", sa.String(length=1000), nullable=True),
        sa.Column("attempt", sa.Integer(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("created_by_id", sa.Integer(), nullable=True),
        sa.Column("decided_by_id", sa.Integer(), nullable=True),
        sa.CheckConstraint(
            "state IN ('planning', 'awaiting_mount', 'measuring', 'solving', 'validating', "
            "'awaiting_approval', 'active', 'rejected', 'failed', 'cancelled')",
            name=op.f("ck_recalibrations_state"),
        ),
        sa.ForeignKeyConstraint(
            ["candidate_version_id"],
            ["parameter_versions.id"],
            name=op.f("fk_recalibrations_candidate_version_id_parameter_versions"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["cell_id"],
            ["cells.id"],
            name=op.f("fk_recalibrations_cell_id_cells"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["created_by_id"],
            ["users.id"],
            name=op.f("fk_recalibrations_created_by_id_users"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["decided_by_id"],
            ["users.id"],
            name=op.f("fk_recalibrations_decided_by_id_users"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["previous_version_id"],
            ["parameter_versions.id"],
            name=op.f("fk_recalibrations_previous_version_id_parameter_versions"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_recalibrations_robot_id_robots"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["session_id"],
            ["measurement_sessions.id"],
            name=op.f("fk_recalibrations_session_id_measurement_sessions"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_recalibrations")),
    )
    with op.batch_alter_table("recalibrations", schema=None) as batch_op:
        batch_op.create_index(
            "ix_recalibrations_robot_id_state", ["robot_id", "state"], unique=False
        )

    op.create_table(
        "alarm_comments",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("alarm_id", sa.Integer(), nullable=False),
        sa.Column("user_id", sa.Integer(), nullable=True),
        sa.Column("text", sa.String(length=2000), nullable=False),
        sa.Column("at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(
            ["alarm_id"],
            ["alarms.id"],
            name=op.f("fk_alarm_comments_alarm_id_alarms"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["user_id"],
            ["users.id"],
            name=op.f("fk_alarm_comments_user_id_users"),
            ondelete="SET NULL",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_alarm_comments")),
    )
    with op.batch_alter_table("alarm_comments", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_alarm_comments_alarm_id"), ["alarm_id"], unique=False)

    op.create_table(
        "notifications",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("alarm_id", sa.Integer(), nullable=False),
        sa.Column("event", sa.String(length=32), nullable=False),
        sa.Column("url", sa.String(length=500), nullable=False),
        sa.Column("payload", JSON, nullable=False),
        sa.Column("state", sa.String(length=16), nullable=False),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("last_error", sa.String(length=1000), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("sent_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint(
            "state IN ('pending', 'sent', 'failed')", name=op.f("ck_notifications_state")
        ),
        sa.ForeignKeyConstraint(
            ["alarm_id"],
            ["alarms.id"],
            name=op.f("fk_notifications_alarm_id_alarms"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_notifications")),
    )
    with op.batch_alter_table("notifications", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_notifications_alarm_id"), ["alarm_id"], unique=False)
        batch_op.create_index("ix_notifications_state", ["state"], unique=False)

    op.create_table(
        "monitor_states",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("level", sa.String(length=16), nullable=False),
        sa.Column("checks_at_level", sa.Integer(), nullable=False),
        sa.Column("value_mm", sa.Double(), nullable=True),
        sa.Column("updated_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("kind IN ('robot', 'device')", name=op.f("ck_monitor_states_kind")),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_monitor_states_robot_id_robots"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_monitor_states")),
        sa.UniqueConstraint("robot_id", "kind", name=op.f("uq_monitor_states_robot_id_kind")),
    )
    with op.batch_alter_table("alarms", schema=None) as batch_op:
        batch_op.add_column(sa.Column("check_id", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("last_check_id", sa.Integer(), nullable=True))
        batch_op.add_column(
            sa.Column("condition_cleared_at", sa.DateTime(timezone=True), nullable=True)
        )
        batch_op.create_foreign_key(
            batch_op.f("fk_alarms_check_id_check_results"),
            "check_results",
            ["check_id"],
            ["id"],
            ondelete="SET NULL",
        )
        batch_op.create_foreign_key(
            batch_op.f("fk_alarms_last_check_id_check_results"),
            "check_results",
            ["last_check_id"],
            ["id"],
            ondelete="SET NULL",
        )

    with op.batch_alter_table("cells", schema=None) as batch_op:
        batch_op.add_column(sa.Column("webhook_url", sa.String(length=500), nullable=True))

    with op.batch_alter_table("fixtures", schema=None) as batch_op:
        batch_op.add_column(sa.Column("base_origin_mm", JSON, nullable=True))
        batch_op.add_column(sa.Column("base_yaw_deg", sa.Double(), nullable=True))

    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("purpose", sa.String(length=16), nullable=False, server_default="check")
        )
        batch_op.add_column(sa.Column("recalibration_id", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("check_set_id", sa.Integer(), nullable=True))
        batch_op.create_index(
            batch_op.f("ix_jobs_recalibration_id"), ["recalibration_id"], unique=False
        )
        batch_op.create_foreign_key(
            batch_op.f("fk_jobs_recalibration_id_recalibrations"),
            "recalibrations",
            ["recalibration_id"],
            ["id"],
            ondelete="CASCADE",
        )
        batch_op.create_foreign_key(
            batch_op.f("fk_jobs_check_set_id_check_sets"),
            "check_sets",
            ["check_set_id"],
            ["id"],
            ondelete="SET NULL",
        )

    with op.batch_alter_table("readings", schema=None) as batch_op:
        batch_op.create_unique_constraint(
            batch_op.f("uq_readings_job_id_target_id"), ["job_id", "target_id"]
        )

    with op.batch_alter_table("robots", schema=None) as batch_op:
        batch_op.add_column(
            sa.Column("hysteresis_mm", sa.Double(), nullable=False, server_default="0.05")
        )
        batch_op.add_column(
            sa.Column("stop_on_alarm", sa.Boolean(), nullable=False, server_default=sa.true())
        )
        batch_op.add_column(
            sa.Column("check_targets_k", sa.Integer(), nullable=False, server_default="6")
        )
        batch_op.add_column(
            sa.Column("recalibration_n", sa.Integer(), nullable=False, server_default="30")
        )


def downgrade() -> None:
    with op.batch_alter_table("robots", schema=None) as batch_op:
        batch_op.drop_column("recalibration_n")
        batch_op.drop_column("check_targets_k")
        batch_op.drop_column("stop_on_alarm")
        batch_op.drop_column("hysteresis_mm")

    with op.batch_alter_table("readings", schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f("uq_readings_job_id_target_id"), type_="unique")

    with op.batch_alter_table("jobs", schema=None) as batch_op:
        batch_op.drop_constraint(batch_op.f("fk_jobs_check_set_id_check_sets"), type_="foreignkey")
        batch_op.drop_constraint(
            batch_op.f("fk_jobs_recalibration_id_recalibrations"), type_="foreignkey"
        )
        batch_op.drop_index(batch_op.f("ix_jobs_recalibration_id"))
        batch_op.drop_column("check_set_id")
        batch_op.drop_column("recalibration_id")
        batch_op.drop_column("purpose")

    with op.batch_alter_table("fixtures", schema=None) as batch_op:
        batch_op.drop_column("base_yaw_deg")
        batch_op.drop_column("base_origin_mm")

    with op.batch_alter_table("cells", schema=None) as batch_op:
        batch_op.drop_column("webhook_url")

    with op.batch_alter_table("alarms", schema=None) as batch_op:
        batch_op.drop_constraint(
            batch_op.f("fk_alarms_last_check_id_check_results"), type_="foreignkey"
        )
        batch_op.drop_constraint(batch_op.f("fk_alarms_check_id_check_results"), type_="foreignkey")
        batch_op.drop_column("condition_cleared_at")
        batch_op.drop_column("last_check_id")
        batch_op.drop_column("check_id")

    op.drop_table("monitor_states")
    with op.batch_alter_table("notifications", schema=None) as batch_op:
        batch_op.drop_index("ix_notifications_state")
        batch_op.drop_index(batch_op.f("ix_notifications_alarm_id"))

    op.drop_table("notifications")
    with op.batch_alter_table("alarm_comments", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_alarm_comments_alarm_id"))

    op.drop_table("alarm_comments")
    with op.batch_alter_table("recalibrations", schema=None) as batch_op:
        batch_op.drop_index("ix_recalibrations_robot_id_state")

    op.drop_table("recalibrations")
    with op.batch_alter_table("check_results", schema=None) as batch_op:
        batch_op.drop_index("ix_check_results_robot_id_evaluated_at")
        batch_op.drop_index(batch_op.f("ix_check_results_cell_id"))

    op.drop_table("check_results")
    with op.batch_alter_table("check_sets", schema=None) as batch_op:
        batch_op.drop_index(
            "uq_check_sets_current_robot_id",
            sqlite_where=sa.text("is_current"),
            postgresql_where=sa.text("is_current"),
        )
        batch_op.drop_index(batch_op.f("ix_check_sets_robot_id"))

    op.drop_table("check_sets")
