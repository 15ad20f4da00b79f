"""Engine factory: a URL or a plain path becomes a configured SQLAlchemy engine.

A plain path (no ``://``) means a SQLite file. SQLite connections get, on every connect:

* ``journal_mode=WAL`` — readers (the server) never block the single writer (the
  precompute coordinator) and vice versa;
* ``foreign_keys=ON`` — SQLite ignores foreign keys unless asked;
* ``busy_timeout`` — a second writer waits instead of failing with "database is locked";
* ``synchronous=NORMAL`` — durable at each WAL checkpoint, safe against process kills
  (only an OS crash can lose the last transactions, never corrupt the file).

pysqlite's own transaction handling is switched off and SQLAlchemy emits ``BEGIN``
itself (the recipe in the SQLAlchemy SQLite dialect docs), so a read transaction is a
real snapshot and writer sessions can ask for ``BEGIN IMMEDIATE``.
"""

from __future__ import annotations

import os
from pathlib import Path

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

DEFAULT_BUSY_TIMEOUT_MS = 30_000


def to_url(url_or_path: str | os.PathLike) -> str:
    """``lib.sqlite`` → ``sqlite:////abs/lib.sqlite``; a URL is returned unchanged."""
    text = os.fspath(url_or_path)
    if "://" in text:
        return text
    if not text:
        raise ValueError("db: empty database path")
    return "sqlite:///" + str(Path(text).expanduser().resolve())


def make_engine(url_or_path: str | os.PathLike, *, busy_timeout_ms: int = DEFAULT_BUSY_TIMEOUT_MS, echo: bool = False) -> Engine:
    """Create an engine for ``url_or_path`` (SQLite gets WAL, foreign keys, busy timeout).

    The schema is not touched; call :func:`library_db.migrate.init_db` (idempotent
    ``alembic upgrade head``) before the first use of a new database.
    """
    url = to_url(url_or_path)
    is_sqlite = url.startswith("sqlite")
    kwargs: dict = {"echo": echo, "future": True}
    if is_sqlite:
        # the coordinator thread and the progress/reader threads may share the engine
        kwargs["connect_args"] = {"check_same_thread": False, "timeout": busy_timeout_ms / 1000}
    engine = create_engine(url, **kwargs)
    if is_sqlite:
        _configure_sqlite(engine, busy_timeout_ms)
    return engine


def _set_wal(cur, timeout_s: float) -> None:
    """``PRAGMA journal_mode=WAL``, retried while another process holds the new file's lock:
    SQLite can refuse the mode change with "database is locked" without waiting on the busy
    handler."""
    import sqlite3
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            cur.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() > deadline:
                raise
            time.sleep(0.05)


def _configure_sqlite(engine: Engine, busy_timeout_ms: int) -> None:
    in_memory = engine.url.database in (None, "", ":memory:")

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_conn, _record):  # pragma: no cover - exercised through every test
        dbapi_conn.isolation_level = None  # we emit BEGIN ourselves (see module docstring)
        cur = dbapi_conn.cursor()
        if not in_memory:
            _set_wal(cur, busy_timeout_ms / 1000)
            cur.execute("PRAGMA synchronous=NORMAL")
        cur.execute("PRAGMA foreign_keys=ON")
        cur.execute(f"PRAGMA busy_timeout={int(busy_timeout_ms)}")
        cur.close()

    @event.listens_for(engine, "begin")
    def _on_begin(conn):
        mode = conn.get_execution_options().get("sqlite_begin", "DEFERRED")
        conn.exec_driver_sql(f"BEGIN {mode}")


def is_sqlite(engine: Engine) -> bool:
    return engine.url.get_backend_name() == "sqlite"


def session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def writer_session(engine: Engine) -> Session:
    """A session whose transactions take the SQLite write lock up front (``BEGIN IMMEDIATE``).

    A deferred transaction that reads first and writes later can fail with SQLITE_BUSY
    without waiting on busy_timeout (SQLite avoids the deadlock by refusing); taking the
    lock at BEGIN makes the busy timeout apply.
    """
    if is_sqlite(engine):
        return Session(engine.execution_options(sqlite_begin="IMMEDIATE"), expire_on_commit=False)
    return Session(engine, expire_on_commit=False)
