"""The SQLite writer's turn: ingests queue for the database instead of at its busy handler.

SQLite lets one writer in at a time; the others retry on a back-off of 1, 2, 5, 10 ... ms
(its busy handler), so concurrent requests sleep while the file is already free. Queued
on a lock they follow each other at once; the reads and the computing before the writes
stay concurrent. The threads of one process queue on one lock per engine; the processes
(``hvi serve --workers N``) on an exclusive ``flock`` of ``<database>-writer.lock``,
which the kernel lets go when its process dies, so a killed worker never leaves it held.
Other writers (imports, calibrations) still meet at the busy handler. An in-memory SQLite
store has no file: its threads queue on the process's lock alone. PostgreSQL's writers
overlap, and nothing here applies to them.

A server's engine bounds the wait for the turn and SQLite's lock together by its
:class:`~db.session.WriterGate` (about a second; 50 ms once a writer gave up, until one
gets in): held by another process, the store answers 503 at once instead of queueing.

Use: ``with writing(session):`` around an ingest and its commit, and
:func:`hold_writer` just before its first write.
"""

from __future__ import annotations

import fcntl
import os
import threading
import time
import weakref
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from sqlalchemy import Engine
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from sqlalchemy.orm import Session

from db import session as store

#: ``session.info`` key: present inside :func:`writing`, the held turn once taken.
WRITING = "hvi.ingest.writing"
#: How often a writer polls the lock file another process holds: fast for the first
#: turns' worth of waiting (each poll's delay is the file's idle time), then slower; the
#: measurements behind these in docs/api.md (the ingest path's figures).
FILE_LOCK_POLL_S = 0.0001
FILE_LOCK_FAST_S = 0.005
FILE_LOCK_SLOW_POLL_S = 0.001
#: A turn that took longer than this leaves SQLite only what is left of the writer's wait.
TURN_SLACK_MS = 20


@dataclass
class Writer:
    """One engine's writer: the process's lock, and the open lock file beside its SQLite
    database (made at the first turn)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    file: int | None = None
    opening: threading.Lock = field(default_factory=threading.Lock)


_WRITERS: weakref.WeakKeyDictionary[Engine, Writer] = weakref.WeakKeyDictionary()
_WRITERS_LOCK = threading.Lock()


def writer_of(engine: Engine) -> Writer:
    """The engine's :class:`Writer` (one per engine and process)."""
    with _WRITERS_LOCK:
        return _WRITERS.setdefault(engine, Writer())


class WriterHold:
    """One writer's turn: the process's lock, then (an SQLite file at ``path``) the
    exclusive ``flock`` of ``<path>-writer.lock``."""

    def __init__(self, writer: Writer, path: str | None) -> None:
        self.writer = writer
        self.path = path
        self.file_held = False

    def acquire(self, timeout_s: float) -> bool:
        """Wait at most ``timeout_s`` for the turn; ``False`` if it did not come."""
        deadline = time.monotonic() + timeout_s
        writer = self.writer
        if not writer.lock.acquire(timeout=timeout_s):
            return False
        if self.path is None:
            return True
        with writer.opening:
            if writer.file is None:
                fd = os.open(
                    f"{self.path}-writer.lock", os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644
                )
                writer.file = fd
                weakref.finalize(writer, os.close, fd)
        fast_until = time.monotonic() + FILE_LOCK_FAST_S
        while True:
            try:
                fcntl.flock(writer.file, fcntl.LOCK_EX | fcntl.LOCK_NB)
                self.file_held = True
                return True
            except BlockingIOError:
                now = time.monotonic()
                if now > deadline:
                    writer.lock.release()
                    return False
                time.sleep(FILE_LOCK_POLL_S if now < fast_until else FILE_LOCK_SLOW_POLL_S)

    def release(self) -> None:
        if self.file_held and self.writer.file is not None:
            fcntl.flock(self.writer.file, fcntl.LOCK_UN)
            self.file_held = False
        self.writer.lock.release()


@contextmanager
def writing(session: Session) -> Iterator[None]:
    """Around an ingest and its commit: on SQLite, its writes (from :func:`hold_writer`
    to the commit) take the writer's turn; an error rolls back before the turn is let go,
    so the next writer finds the file free."""
    session.info[WRITING] = None
    try:
        yield
    except BaseException:
        if session.info.get(WRITING) is not None:
            session.rollback()
        raise
    finally:
        held = session.info.pop(WRITING, None)
        if held is not None:
            held.release()


def hold_writer(session: Session) -> None:
    """Inside :func:`writing` on SQLite: wait for the writer's turn, then for SQLite's lock,
    no longer than the wait in force for the two together (the store is busy: then a
    ``TimeoutError`` or SQLite's "database is locked", each answered 503). A server's
    engine has a :class:`~db.session.WriterGate`: its wait (about a second, 50 ms while
    the gate is closed) bounds both, and a turn not come in time closes the gate; an
    engine without one waits up to the busy timeout for each. Elsewhere, or outside
    :func:`writing`, nothing."""
    waiting = WRITING in session.info and session.info[WRITING] is None
    if not waiting:
        return
    connection = session.connection()
    engine = connection.engine
    if engine.dialect.name != "sqlite":
        return
    database = engine.url.database
    file = database if database and database != ":memory:" else None
    hold = WriterHold(writer_of(engine), os.path.abspath(file) if file else None)
    gate = store.gate_of(engine)
    wait_ms = gate.busy_timeout_ms() if gate is not None else store.SQLITE_BUSY_TIMEOUT_MS
    started = time.monotonic()
    if not hold.acquire(wait_ms / 1000):
        if gate is not None:
            gate.close()
        raise PoolTimeoutError("the store is busy with other writers")
    session.info[WRITING] = hold
    if gate is not None:
        # What is left of the wait is SQLite's to use (its busy timeout), when the turn
        # took a noticeable part of it; the next checkout gives the connection the gate's.
        left_ms = wait_ms - (time.monotonic() - started) * 1000
        if left_ms < wait_ms - TURN_SLACK_MS:
            pooled = connection.connection
            store.set_busy_timeout(pooled.dbapi_connection, pooled.info, max(1, int(left_ms)))
