"""A server's SQLite writers behind their gate (``db.session.WriterGate``): a second's
wait while writers get in, 50 ms from the first that gave up on SQLite's lock until one
gets in again; the ingest's turn bounded by the same wait. PostgreSQL's engines have no
gate: nothing of this changes them."""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import Engine, text
from sqlalchemy.exc import OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError

from backend.services import writer_lock
from db import session as store
from db.session import gate_of, make_engine, make_sessionmaker


@pytest.fixture
def database(tmp_path: Path) -> str:
    path = tmp_path / "hvi.db"
    engine = make_engine(f"sqlite:///{path}")
    with engine.begin() as connection:
        connection.execute(text("CREATE TABLE t (x INTEGER)"))
    engine.dispose()
    return str(path)


@pytest.fixture
def server(database: str) -> Iterator[Engine]:
    engine = make_engine(f"sqlite:///{database}", writer_gate=True)
    yield engine
    engine.dispose()


def _busy_timeout(engine: Engine) -> int:
    with engine.connect() as connection:
        return int(connection.exec_driver_sql("PRAGMA busy_timeout").scalar_one())


def _insert(engine: Engine, x: int) -> None:
    with make_sessionmaker(engine)() as session:
        session.execute(text("INSERT INTO t (x) VALUES (:x)"), {"x": x})
        session.commit()


def _rows(database: str) -> list[int]:
    with sqlite3.connect(database) as connection:
        return [x for (x,) in connection.execute("SELECT x FROM t ORDER BY x")]


@pytest.fixture
def held(database: str) -> Iterator[sqlite3.Connection]:
    """Another process's writer holding SQLite's lock (until it rolls back)."""
    blocker = sqlite3.connect(database, isolation_level=None)
    blocker.execute("BEGIN IMMEDIATE")
    yield blocker
    if blocker.in_transaction:
        blocker.execute("ROLLBACK")
    blocker.close()


def test_a_writer_giving_up_closes_the_gate_until_a_write_gets_in(
    server: Engine, database: str, held: sqlite3.Connection
) -> None:
    gate = gate_of(server)
    assert gate is not None and not gate.closed
    assert _busy_timeout(server) == store.SERVER_BUSY_TIMEOUT_MS == 1000
    with pytest.raises(OperationalError, match="locked"):
        _insert(server, 1)
    assert gate.closed and gate.closings == 1
    assert _busy_timeout(server) == store.GATE_CLOSED_BUSY_TIMEOUT_MS == 50
    with pytest.raises(OperationalError, match="locked"):  # still held: still closed
        _insert(server, 2)
    assert gate.closed and gate.closings == 1
    held.execute("ROLLBACK")
    _insert(server, 3)  # the lock is free: the first write gets in and opens the gate
    assert not gate.closed
    assert _busy_timeout(server) == 1000
    assert _rows(database) == [3]  # the writers that gave up wrote nothing


def test_a_read_does_not_open_the_gate(
    server: Engine, database: str, held: sqlite3.Connection
) -> None:
    gate = gate_of(server)
    assert gate is not None
    with pytest.raises(OperationalError):
        _insert(server, 1)
    with make_sessionmaker(server)() as session:  # readers pass the lock (WAL) and commit
        assert session.execute(text("SELECT count(*) FROM t")).scalar_one() == 0
        session.commit()
    assert gate.closed


def test_an_ingest_turn_not_coming_in_time_closes_the_gate(
    server: Engine, database: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(store, "SERVER_BUSY_TIMEOUT_MS", 100)
    gate = gate_of(server)
    assert gate is not None
    turn = writer_lock.writer_of(server).lock
    turn.acquire()  # another thread of the process is writing, and stays
    try:
        with (
            make_sessionmaker(server)() as session,
            pytest.raises(PoolTimeoutError, match="busy"),
            writer_lock.writing(session),
        ):
            writer_lock.hold_writer(session)
    finally:
        turn.release()
    assert gate.closed
    with make_sessionmaker(server)() as session, writer_lock.writing(session):
        writer_lock.hold_writer(session)
        session.execute(text("INSERT INTO t (x) VALUES (7)"))
        session.commit()
    assert not gate.closed and _rows(database) == [7]


def test_a_long_turn_leaves_sqlite_the_rest_of_the_wait(
    server: Engine, database: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A turn that took a noticeable part of the wait: SQLite's busy timeout is what is
    left of it, and the connection's next checkout has the gate's again."""
    monkeypatch.setattr(store, "SERVER_BUSY_TIMEOUT_MS", 60_000)
    turn = writer_lock.writer_of(server).lock
    turn.acquire()
    releaser = threading.Timer(0.5, turn.release)
    releaser.start()
    try:
        with make_sessionmaker(server)() as session, writer_lock.writing(session):
            writer_lock.hold_writer(session)
            left = session.connection().exec_driver_sql("PRAGMA busy_timeout").scalar_one()
            session.rollback()
    finally:
        releaser.join()
    assert 0 < int(left) < 60_000 - writer_lock.TURN_SLACK_MS
    assert _busy_timeout(server) == 60_000


def test_tools_and_postgresql_have_no_gate(database: str, migrated_url: str) -> None:
    tools = make_engine(f"sqlite:///{database}")
    served = make_engine(migrated_url, writer_gate=True)
    try:
        assert gate_of(tools) is None
        assert _busy_timeout(tools) == store.SQLITE_BUSY_TIMEOUT_MS == 5000
        if served.dialect.name == "postgresql":
            assert gate_of(served) is None
        else:
            assert gate_of(served) is not None
    finally:
        tools.dispose()
        served.dispose()
