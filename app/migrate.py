"""Alembic from code: ``multical serve`` migrates on start; the tests build databases so.

On PostgreSQL the upgrade holds an advisory lock, so API replicas starting together migrate
one after the other (the later ones find the schema at head and do nothing).
"""

from __future__ import annotations

import sysconfig
from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import text

from app.db import is_sqlite, make_engine


def alembic_home() -> Path:
    """The folder holding alembic.ini and migrations/: the source tree (a checkout or an
    editable install), else ``<prefix>/share/multical``, where a built wheel installs them
    (pyproject.toml's data-files)."""
    homes = (
        Path(__file__).resolve().parents[1],
        Path(sysconfig.get_path("data")) / "share" / "multical",
    )
    for home in homes:
        if (home / "alembic.ini").is_file() and (home / "migrations" / "env.py").is_file():
            return home
    raise RuntimeError(
        f"no alembic.ini with migrations/ in {' or '.join(map(str, homes))}: reinstall "
        "multical (its wheel installs them) or run it from its source tree"
    )


ROOT = alembic_home()
MIGRATION_LOCK_ID = 0x6D63_6C01  # "mcl" 1: any fixed number shared by all replicas


def alembic_config(url: str) -> Config:
    cfg = Config(str(ROOT / "alembic.ini"))
    cfg.set_main_option("script_location", str(ROOT / "migrations"))
    cfg.set_main_option("sqlalchemy.url", url.replace("%", "%%"))
    cfg.attributes["configure_logging"] = False
    return cfg


def upgrade(url: str, revision: str = "head") -> None:
    cfg = alembic_config(url)
    if is_sqlite(url):
        command.upgrade(cfg, revision)
        return
    engine = make_engine(url, pool_size=1)
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT pg_advisory_lock(:k)"), {"k": MIGRATION_LOCK_ID})
            conn.commit()
            try:
                cfg.attributes["connection"] = conn
                command.upgrade(cfg, revision)
            finally:
                conn.execute(text("SELECT pg_advisory_unlock(:k)"), {"k": MIGRATION_LOCK_ID})
                conn.commit()
    finally:
        engine.dispose()


def downgrade(url: str, revision: str = "base") -> None:
    command.downgrade(alembic_config(url), revision)
