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

A server's SQLite engine (``writer_gate=True``) has a :class:`WriterGate`: its writers wait
for SQLite's lock at most :data:`SERVER_BUSY_TIMEOUT_MS` (not the tools' 5 s), and once one
has given up (another process holds the lock: ``SQLITE_BUSY``), every writer after it tries
for :data:`GATE_CLOSED_BUSY_TIMEOUT_MS` only, until one gets in. So while the lock is held
each request that needs it answers 503 within about a second, the ones queued behind the
first too (issue 16: they queued 5 s each, past a PLC bridge's 10 s timeout). The gate is
the process's; nothing is written by a writer that gave up (its transaction rolls back).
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
#: How long a server's writer waits for SQLite's lock (docs/api.md, "503 within about a
#: second"): a turn takes about 2 ms, the longest legitimate writers (a CMM import) well
#: under this.
SERVER_BUSY_TIMEOUT_MS = 1000
#: A server's writer's wait while its gate is closed (a writer gave up and none got in
#: since): long enough for another writer's turn to end, short enough that the requests
#: queued behind one ingest thread answer at once.
GATE_CLOSED_BUSY_TIMEOUT_MS = 50
#: ``connection_record.info`` key: the busy timeout a connection's SQLite has now (ms).
BUSY_MS = "hvi.busy_timeout_ms"
#: ``connection_record.info`` key: the connection's ``total_changes`` at its checkout.
_CHANGES = "hvi.total_changes"
#: A server engine's connections checkpoint themselves only past this many WAL pages.
SERVER_AUTOCHECKPOINT_PAGES = 20000
CHECKPOINT_EVERY_S = 0.5


def _sqlite_pragmas(dbapi_connection: Any, record: Any) -> None:
    cursor = dbapi_connection.cursor()
    cursor.execute("PRAGMA journal_mode=WAL")
    cursor.execute("PRAGMA synchronous=NORMAL")
    cursor.execute("PRAGMA foreign_keys=ON")
    cursor.execute(f"PRAGMA busy_timeout={SQLITE_BUSY_TIMEOUT_MS}")
    cursor.close()
    record.info[BUSY_MS] = SQLITE_BUSY_TIMEOUT_MS


def set_busy_timeout(dbapi_connection: Any, info: dict[Any, Any], ms: int) -> None:
    """Give an SQLite connection the busy timeout ``ms`` (``info``: its record's, which
    keeps what it has); nothing when it has it already."""
    if info.get(BUSY_MS) != ms:
        dbapi_connection.execute(f"PRAGMA busy_timeout={int(ms)}")
        info[BUSY_MS] = ms


def _is_busy(error: BaseException | None) -> bool:
    """SQLite's "database is locked" (``SQLITE_BUSY``, extended codes included)."""
    code = getattr(error, "sqlite_errorcode", None)
    return isinstance(error, sqlite3.OperationalError) and code is not None and code & 0xFF == 5


class WriterGate:
    """A server engine's SQLite writers, as one process sees them: open while they get in,
    closed from a writer giving up on SQLite's lock (or on its turn, ``close()``) until
    a write gets in again (a connection that changed rows is given back to the pool).

    :meth:`busy_timeout_ms` is a writer's wait now: :data:`SERVER_BUSY_TIMEOUT_MS` open,
    :data:`GATE_CLOSED_BUSY_TIMEOUT_MS` closed; every connection checked out of the pool
    gets it (a ``PRAGMA`` only when it changes).
    """

    def __init__(self) -> None:
        self.closed = False
        self.closings = 0  # how often it closed (tests, logs)

    def busy_timeout_ms(self) -> int:
        return GATE_CLOSED_BUSY_TIMEOUT_MS if self.closed else SERVER_BUSY_TIMEOUT_MS

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            self.closings += 1

    def open(self) -> None:
        self.closed = False

    def install(self, engine: Engine) -> None:
        """Listen to ``engine``'s pool and dialect: a checkout takes the wait, a busy error
        closes, a connection given back after changing rows opens. (No connection events:
        a listener of those puts every statement of the engine on SQLAlchemy's slower path,
        some 0.3 ms a write transaction.)"""
        event.listen(engine, "connect", self._on_connect)
        event.listen(engine, "checkout", self._on_checkout)
        event.listen(engine, "checkin", self._on_checkin)
        event.listen(engine, "handle_error", self._on_error)

    def _on_connect(self, dbapi_connection: Any, record: Any) -> None:
        set_busy_timeout(dbapi_connection, record.info, self.busy_timeout_ms())

    def _on_checkout(self, dbapi_connection: Any, record: Any, _proxy: Any) -> None:
        set_busy_timeout(dbapi_connection, record.info, self.busy_timeout_ms())
        record.info[_CHANGES] = dbapi_connection.total_changes

    def _on_checkin(self, dbapi_connection: Any, record: Any) -> None:
        # Rows changed while it was out: a write of this connection got SQLite's lock.
        changed = dbapi_connection is not None and (
            dbapi_connection.total_changes != record.info.get(_CHANGES)
        )
        if self.closed and changed:
            self.open()

    def _on_error(self, context: Any) -> None:
        if _is_busy(context.original_exception):
            self.close()


_GATES: weakref.WeakKeyDictionary[Engine, WriterGate] = weakref.WeakKeyDictionary()


def gate_of(engine: Engine) -> WriterGate | None:
    """The engine's :class:`WriterGate`; ``None`` if it has none (not a server's SQLite)."""
    return _GATES.get(engine)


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


def make_engine(
    url: str,
    *,
    checkpoint_in_background: bool = False,
    writer_gate: bool = False,
    **kwargs: Any,
) -> Engine:
    """An engine for ``url``; for SQLite the file's folder is created and WAL is on.

    ``checkpoint_in_background``: for a server's engine on an SQLite file, WAL
    checkpoints are run by a daemon thread instead of by the committing request.
    ``writer_gate``: for a server's engine on SQLite, its writers' waits are bounded by a
    :class:`WriterGate` (``gate_of(engine)``). Neither changes anything on PostgreSQL.
    """
    parsed = make_url(url)
    if parsed.get_backend_name() == "sqlite":
        file = parsed.database and parsed.database != ":memory:"
        if file:
            Path(str(parsed.database)).parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"check_same_thread": False}, **kwargs)
        event.listen(engine, "connect", _sqlite_pragmas)
        if writer_gate:
            gate = WriterGate()
            gate.install(engine)
            _GATES[engine] = gate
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
