"""Engines and sessions for the store.

SQLite gets WAL mode (readers never block the writer), ``synchronous=NORMAL`` (durable
across a process kill, which is what WAL guarantees) and a busy timeout, so a
concurrent writer waits instead of failing at once.

A server's engine (``make_engine(url, checkpoint_in_background=True)``, the API's) also
moves SQLite's WAL checkpoints off the requests: left to itself, the commit that takes
the WAL past 1000 pages copies them into the database and syncs it, inside that
request's latency (docs/api.md: it was the ingest's p99). Its connections checkpoint only past
:data:`SERVER_AUTOCHECKPOINT_PAGES` (a safety net), and a daemon thread runs a
``PASSIVE`` checkpoint (which never blocks readers or the writer) every
:data:`CHECKPOINT_EVERY_S`.
"""

from __future__ import annotations

import sqlite3
import threading
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

SQLITE_BUSY_TIMEOUT_MS = 5000
#: A server engine's connections checkpoint themselves only past this many WAL pages.
SERVER_AUTOCHECKPOINT_PAGES = 20000
CHECKPOINT_EVERY_S = 0.5


def _sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA synchronous=NORMAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
    cursor.close()


def _server_pragmas(dbapi_connection: Any, _record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute(f"PRAGMA wal_autocheckpoint={SERVER_AUTOCHECKPOINT_PAGES}")
    cursor.close()


def _checkpoint_loop(path: str, stop: threading.Event) -> None:
    """``PRAGMA wal_checkpoint(PASSIVE)`` on ``path`` every few tenths of a second."""
    connection: sqlite3.Connection | None = None
    while not stop.wait(CHECKPOINT_EVERY_S):
        try:
            if connection is None:
                connection = sqlite3.connect(path, timeout=0, check_same_thread=False)
            connection.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchall()
        except sqlite3.Error:
            # Busy (another checkpoint runs) or the file went away: try again later.
            if connection is not None:
                connection.close()
                connection = None
    if connection is not None:
        connection.close()


def _checkpoint_in_background(engine: Engine, path: str) -> None:
    stop = threading.Event()
    thread = threading.Thread(
        target=_checkpoint_loop, args=(path, stop), name="sqlite-checkpoint", daemon=True
    )
    weakref.finalize(engine, stop.set)
    event.listen(engine, "engine_disposed", lambda _engine: stop.set())
    thread.start()


def make_engine(url: str, *, checkpoint_in_background: bool = False, **kwargs: Any) -> Engine:
    """An engine for ``url``; for SQLite the file's folder is created and WAL is on.

    ``checkpoint_in_background``: for a server's engine on an SQLite file, WAL
    checkpoints are run by a daemon thread instead of by the committing request.
    """
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        file = parsed.database and parsed.database != ":memory:"
        if file:
            Path(str(parsed.database)).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"check_same_thread": False}, **kwargs)
        event.listen(engine, "connect", _sqlite_pragmas)
        if checkpoint_in_background and file:
            event.listen(engine, "connect", _server_pragmas)
            _checkpoint_in_background(engine, str(parsed.database))
        return engine
    return create_engine(url, pool_pre_ping=True, **kwargs)


def make_sessionmaker(engine: Engine) -> sessionmaker[Session]:
    """Sessions that keep loaded attributes after commit (answers are built after it)."""
    return sessionmaker(engine, expire_on_commit=False)


@contextmanager
def transaction(factory: sessionmaker[Session]) -> Iterator[Session]:
    """One unit of work: committed whole on success, rolled back whole on any error."""
    with factory() as session, session.begin():
        yield session
