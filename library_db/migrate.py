"""Alembic from code: ``init_db(engine)`` is ``alembic upgrade head`` without alembic.ini."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine

MIGRATIONS = Path(__file__).with_name("migrations")


def alembic_config(engine: Engine | None = None) -> Config:
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS))
    if engine is not None:
        cfg.set_main_option("sqlalchemy.url", engine.url.render_as_string(hide_password=False).replace("%", "%%"))
    return cfg


def head_revision() -> str:
    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as conn:
        return MigrationContext.configure(conn).get_current_revision()


# any fixed key: every rtlib process upgrading the same PostgreSQL database takes this lock
_PG_MIGRATION_LOCK = 0x72746C6962


def _locked_begin(engine: Engine):
    """A transaction that holds the database's migration lock until it ends.

    Two processes initialising one new database at once (two coordinators) must not both
    create the tables: SQLite takes its write lock at ``BEGIN IMMEDIATE`` (the second waits
    on the busy timeout), PostgreSQL a transaction-scoped advisory lock.
    """
    if engine.dialect.name == "sqlite":
        return engine.execution_options(sqlite_begin="IMMEDIATE").begin()
    return engine.begin()


def upgrade(engine: Engine, revision: str = "head") -> None:
    """Bring the schema of ``engine``'s database to ``revision`` (idempotent, one process at a time)."""
    cfg = alembic_config(engine)
    with _locked_begin(engine) as conn:
        if conn.dialect.name == "postgresql":
            conn.exec_driver_sql(f"SELECT pg_advisory_xact_lock({_PG_MIGRATION_LOCK})")
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, revision)


def downgrade(engine: Engine, revision: str) -> None:
    cfg = alembic_config(engine)
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.downgrade(cfg, revision)


def init_db(engine: Engine) -> Engine:
    """Create or upgrade the schema; cheap when already at head. Returns ``engine``."""
    if current_revision(engine) != head_revision():
        upgrade(engine)
    return engine
