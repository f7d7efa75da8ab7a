"""Alembic environment: the URL comes from the caller (``sqlalchemy.url``), else Settings."""

from __future__ import annotations

from logging.config import fileConfig
from typing import Any

import sqlalchemy as sa
from alembic import context

from app.db import make_engine
from app.models import Base
from app.models.base import UTCDateTime
from app.settings import Settings

config = context.config
if config.config_file_name is not None and config.attributes.get("configure_logging", True):
    fileConfig(config.config_file_name, disable_existing_loggers=False)

target_metadata = Base.metadata


def _url() -> str:
    return config.get_main_option("sqlalchemy.url") or Settings().resolved_database_url


def run_offline() -> None:
    context.configure(url=_url(), target_metadata=target_metadata, literal_binds=True)
    with context.begin_transaction():
        context.run_migrations()


def run_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    engine = make_engine(_url(), pool_size=1)
    try:
        with engine.connect() as conn:
            _run(conn)
    finally:
        engine.dispose()


def render_item(type_: str, obj: object, autogen_context: object) -> str | bool:
    """Autogenerate writes plain types, so migrations never import app.models."""
    if type_ == "type" and isinstance(obj, UTCDateTime):
        return "sa.DateTime(timezone=True)"
    if type_ == "type" and isinstance(obj, sa.JSON):
        return "JSON"  # defined in script.py.mako
    return False


def _run(connection: sa.Connection) -> None:
    # SQLite ALTERs copy the table and drop the old one (batch mode): with foreign keys on, the
    # drop deletes every row that references it ON DELETE CASCADE (an upgrade to 0005 emptied
    # recalibrations). Off for the migration - the pragma is a no-op inside a transaction, so
    # before it begins - then the references are checked and the setting restored.
    # on the driver's connection: SQLAlchemy's would BEGIN first (app.db emits BEGIN itself)
    sqlite = connection.dialect.name == "sqlite"
    raw: Any = connection.connection.driver_connection if sqlite else None
    if sqlite:
        if connection.in_transaction():
            connection.commit()
        raw.execute("PRAGMA foreign_keys=OFF")
    try:
        _migrate(connection)
    finally:
        if sqlite:
            broken = raw.execute("PRAGMA foreign_key_check").fetchall()
            raw.execute("PRAGMA foreign_keys=ON")
            if broken:
                raise RuntimeError(f"the migration left rows with broken references: {broken[:5]}")


def _migrate(connection: sa.Connection) -> None:
    context.configure(
        connection=connection,
        target_metadata=target_metadata,
        render_as_batch=True,  # SQLite needs table copies for ALTERs
        compare_type=True,
        render_item=render_item,
    )
    with context.begin_transaction():
        context.run_migrations()
    if connection.in_transaction():
        connection.commit()


if context.is_offline_mode():
    run_offline()
else:
    run_online()
