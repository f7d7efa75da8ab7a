"""Frozen verdicts: the ``verdicts`` table (a version judged by the approval gate, with the
levels and numbers it was judged on, and an admin's override of a failure),
``recalibrations.kind`` (``rollback``: a superseded version's fresh validation before it is
active again) and ``parameter_versions.activated_by_id`` (who activated it last: a rollback's
operator, not the first approver).

Rows stored before keep what they have. Each validated recalibration gets its verdict from
its ``validation`` document: the levels the validation wrote there (``warning_mm``,
``alarm_mm``, ``passed``) when it has them, else none (``passed`` and the levels NULL: the
page says "levels not recorded" and an approval needs a new validation); ``judged_at`` is
NULL (the time was not recorded); an override reason becomes the verdict's override by the
recalibration's decider at its end. ``activated_by_id`` starts as the approver. A downgrade
keeps rollbacks as recalibrations without positions.

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-24 12:00:00
"""

from collections.abc import Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

# frozen here, not imported from app.models: a migration must not change when the models do
JSON = sa.JSON().with_variant(postgresql.JSONB(), "postgresql")

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_recalibrations = sa.table(
    "recalibrations",
    sa.column("id", sa.Integer),
    sa.column("robot_id", sa.Integer),
    sa.column("candidate_version_id", sa.Integer),
    sa.column("validation", JSON),
    sa.column("decided_by_id", sa.Integer),
    sa.column("finished_at", sa.DateTime(timezone=True)),
    sa.column("override_reason", sa.String),
)
_verdicts = sa.table(
    "verdicts",
    *(
        sa.column(name, type_)
        for name, type_ in (
            ("robot_id", sa.Integer),
            ("version_id", sa.Integer),
            ("recalibration_id", sa.Integer),
            ("job_id", sa.Integer),
            ("basis", sa.String),
            ("passed", sa.Boolean),
            ("warning_mm", sa.Double),
            ("alarm_mm", sa.Double),
            ("after_rms_mm", sa.Double),
            ("after_max_mm", sa.Double),
            ("before_rms_mm", sa.Double),
            ("before_max_mm", sa.Double),
            ("detail", JSON),
            ("judged_at", sa.DateTime(timezone=True)),
            ("overridden_by_id", sa.Integer),
            ("overridden_at", sa.DateTime(timezone=True)),
            ("override_reason", sa.String),
        )
    ),
)


def _float(v: Any) -> float | None:
    return None if v is None else float(v)


def _backfill() -> None:
    conn = op.get_bind()
    rows = conn.execute(
        sa.select(_recalibrations).where(
            _recalibrations.c.candidate_version_id.is_not(None),
            _recalibrations.c.validation.is_not(None),
        )
    ).all()
    out = []
    for r in rows:
        v = r.validation or {}
        if v.get("after_max_mm") is None:
            continue  # not validated yet: its validation will record its verdict
        recorded = v.get("warning_mm") is not None
        warning = _float(v.get("warning_mm"))
        passed = (
            bool(v["passed"])
            if recorded and v.get("passed") is not None
            else (float(v["after_max_mm"]) < warning if warning is not None else None)
        )
        out.append(
            {
                "robot_id": r.robot_id,
                "version_id": r.candidate_version_id,
                "recalibration_id": r.id,
                "job_id": v.get("job_id"),
                "basis": "validation",
                "passed": passed,
                "warning_mm": warning,
                "alarm_mm": _float(v.get("alarm_mm")),
                "after_rms_mm": _float(v.get("after_rms_mm")),
                "after_max_mm": _float(v.get("after_max_mm")),
                "before_rms_mm": _float(v.get("before_rms_mm")),
                "before_max_mm": _float(v.get("before_max_mm")),
                "detail": {
                    "errors_after_mm": v.get("errors_after_mm") or [],
                    "errors_before_mm": v.get("errors_before_mm") or [],
                    "targets_deg": v.get("targets_deg") or [],
                    "reasons": [],
                },
                "judged_at": None,
                "overridden_by_id": r.decided_by_id if r.override_reason else None,
                "overridden_at": r.finished_at if r.override_reason else None,
                "override_reason": r.override_reason,
            }
        )
    if out:
        conn.execute(sa.insert(_verdicts), out)


def upgrade() -> None:
    op.create_table(
        "verdicts",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("robot_id", sa.Integer(), nullable=False),
        sa.Column("version_id", sa.Integer(), nullable=False),
        sa.Column("recalibration_id", sa.Integer(), nullable=True),
        sa.Column("job_id", sa.Integer(), nullable=True),
        sa.Column("basis", sa.String(length=32), nullable=False),
        sa.Column("passed", sa.Boolean(), nullable=True),
        sa.Column("warning_mm", sa.Double(), nullable=True),
        sa.Column("alarm_mm", sa.Double(), nullable=True),
        sa.Column("after_rms_mm", sa.Double(), nullable=True),
        sa.Column("after_max_mm", sa.Double(), nullable=True),
        sa.Column("before_rms_mm", sa.Double(), nullable=True),
        sa.Column("before_max_mm", sa.Double(), nullable=True),
        sa.Column("detail", JSON, nullable=False),
        sa.Column("judged_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("overridden_by_id", sa.Integer(), nullable=True),
        sa.Column("overridden_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("override_reason", sa.String(length=1000), nullable=True),
        sa.CheckConstraint(
            "basis IN ('validation', 'identification residuals')", name=op.f("ck_verdicts_basis")
        ),
        sa.ForeignKeyConstraint(
            ["overridden_by_id"],
            ["users.id"],
            name=op.f("fk_verdicts_overridden_by_id_users"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["recalibration_id"],
            ["recalibrations.id"],
            name=op.f("fk_verdicts_recalibration_id_recalibrations"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["robot_id"],
            ["robots.id"],
            name=op.f("fk_verdicts_robot_id_robots"),
            ondelete="CASCADE",
        ),
        sa.ForeignKeyConstraint(
            ["version_id"],
            ["parameter_versions.id"],
            name=op.f("fk_verdicts_version_id_parameter_versions"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_verdicts")),
    )
    with op.batch_alter_table("verdicts", schema=None) as batch_op:
        batch_op.create_index(batch_op.f("ix_verdicts_robot_id"), ["robot_id"], unique=False)
        batch_op.create_index(batch_op.f("ix_verdicts_version_id"), ["version_id"], unique=False)
        batch_op.create_index(
            batch_op.f("ix_verdicts_recalibration_id"), ["recalibration_id"], unique=False
        )
    with op.batch_alter_table("recalibrations") as batch:
        batch.add_column(
            sa.Column("kind", sa.String(length=16), nullable=False, server_default="recalibration")
        )
        batch.create_check_constraint(
            op.f("ck_recalibrations_kind"), "kind IN ('recalibration', 'rollback')"
        )
    with op.batch_alter_table("parameter_versions") as batch:
        batch.add_column(sa.Column("activated_by_id", sa.Integer(), nullable=True))
        batch.create_foreign_key(
            op.f("fk_parameter_versions_activated_by_id_users"),
            "users",
            ["activated_by_id"],
            ["id"],
            ondelete="SET NULL",
        )
    op.execute(
        "UPDATE parameter_versions SET activated_by_id = approved_by_id "
        "WHERE activated_at IS NOT NULL"
    )
    _backfill()


def downgrade() -> None:
    with op.batch_alter_table("parameter_versions") as batch:
        batch.drop_constraint(
            op.f("fk_parameter_versions_activated_by_id_users"), type_="foreignkey"
        )
        batch.drop_column("activated_by_id")
    with op.batch_alter_table("recalibrations") as batch:
        batch.drop_constraint(op.f("ck_recalibrations_kind"), type_="check")
        batch.drop_column("kind")
    with op.batch_alter_table("verdicts", schema=None) as batch_op:
        batch_op.drop_index(batch_op.f("ix_verdicts_recalibration_id"))
        batch_op.drop_index(batch_op.f("ix_verdicts_version_id"))
        batch_op.drop_index(batch_op.f("ix_verdicts_robot_id"))
    op.drop_table("verdicts")
