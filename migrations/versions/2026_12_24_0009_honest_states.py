"""Honest states: what the last heartbeat told the cell, and an alarm's value when raised.

- ``cells.stop_flag_heard``: the stop flag the last heartbeat's answer carried (the PLC has
  it): the mount interlock needs a heartbeat reporting the robot idle answered with the flag
  set (app.recalibration.interlock).
- ``cells.last_heard_at``: the plant-clock time (app.clock) of the last heartbeat, what the
  fleet page judges a cell stale by (``last_heartbeat_at`` stays on the wall clock, for the
  gateway's own freshness).
- ``cells.plc_link`` / ``plc_link_since``: the bridge's connection to its PLC as its last
  heartbeat reported it (``connected`` | ``unreachable``, NULL: not reported) and since when.
- ``alarms.raised_value_mm``: the value when the alarm was raised; ``value_mm`` keeps being the
  latest check's. Rows stored before take the value of the check that raised them, else the
  value they hold.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-24 09:00:00
"""

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_RAISED_FROM_CHECK = """
UPDATE alarms SET raised_value_mm = COALESCE(
    (SELECT CASE WHEN alarms.kind = 'robot' THEN c.robot_drift_mm ELSE c.device_offset_mm END
       FROM check_results c WHERE c.id = alarms.check_id),
    value_mm)
"""


# SQLite copies the table to add the CHECK: the copy keeps AUTOINCREMENT (migration 0007)
_CELLS_KWARGS = {"sqlite_autoincrement": True}


def upgrade() -> None:
    with op.batch_alter_table("cells", table_kwargs=_CELLS_KWARGS) as batch:
        batch.add_column(
            sa.Column("stop_flag_heard", sa.Boolean(), nullable=False, server_default=sa.false())
        )
        batch.add_column(sa.Column("last_heard_at", sa.DateTime(timezone=True), nullable=True))
        batch.add_column(sa.Column("plc_link", sa.String(16), nullable=True))
        batch.add_column(sa.Column("plc_link_since", sa.DateTime(timezone=True), nullable=True))
        batch.create_check_constraint(
            op.f("ck_cells_plc_link"),
            "plc_link IS NULL OR plc_link IN ('connected', 'unreachable')",
        )
    with op.batch_alter_table("alarms") as batch:
        batch.add_column(sa.Column("raised_value_mm", sa.Double(), nullable=True))
    op.execute(_RAISED_FROM_CHECK)


def downgrade() -> None:
    with op.batch_alter_table("alarms") as batch:
        batch.drop_column("raised_value_mm")
    with op.batch_alter_table("cells", table_kwargs=_CELLS_KWARGS) as batch:
        batch.drop_constraint(op.f("ck_cells_plc_link"), type_="check")
        batch.drop_column("plc_link_since")
        batch.drop_column("plc_link")
        batch.drop_column("last_heard_at")
        batch.drop_column("stop_flag_heard")
