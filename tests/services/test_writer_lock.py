"""SQLite ingests of several processes queue on the database's writer lock file
(``writer_lock.writing``): one writer at a time across engines and processes, a waiter
gives up after the busy timeout (the store answers 503), and a killed holder never
leaves the file locked."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from sqlalchemy.exc import TimeoutError as PoolTimeoutError

from backend.services import writer_lock
from db.migrate import upgrade
from db.session import make_engine, make_sessionmaker

pytestmark = pytest.mark.sqlite_only


@pytest.fixture
def database(tmp_path: Path) -> str:
    path = tmp_path / "hvi.db"
    upgrade(f"sqlite:///{path}")
    return str(path)


def _hold(path: str) -> writer_lock.WriterHold:
    engine = make_engine(f"sqlite:///{path}")
    return writer_lock.WriterHold(writer_lock.writer_of(engine), path)


def test_a_second_engine_waits_for_the_first_writer_and_then_gets_in(database: str) -> None:
    first, second = _hold(database), _hold(database)
    assert first.acquire(1.0)
    started = time.monotonic()
    assert not second.acquire(0.05)  # the file is held: the waiter gives up at its timeout
    assert time.monotonic() - started >= 0.05
    got: list[float] = []
    waiter = threading.Thread(target=lambda: got.append(float(second.acquire(5.0))))
    waiter.start()
    time.sleep(0.05)
    assert not got  # still waiting
    first.release()
    waiter.join(timeout=5)
    assert got == [1.0]
    second.release()
    assert first.acquire(0.05)  # let go again
    first.release()


def test_a_killed_holder_leaves_the_file_free(database: str) -> None:
    script = textwrap.dedent(
        f"""
        import sys, time
        sys.path.insert(0, {str(Path.cwd())!r})
        from backend.services import writer_lock
        from db.session import make_engine
        engine = make_engine("sqlite:///{database}")
        hold = writer_lock.WriterHold(writer_lock.writer_of(engine), {database!r})
        assert hold.acquire(5.0)
        print("held", flush=True)
        time.sleep(60)
        """
    )
    holder = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        mine = _hold(database)
        assert not mine.acquire(0.05)  # another process holds it
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait(timeout=10)
        assert mine.acquire(2.0)
        mine.release()
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()


def test_an_ingest_that_cannot_get_the_writer_in_time_is_a_busy_store(
    database: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    other = _hold(database)
    assert other.acquire(1.0)
    monkeypatch.setattr(writer_lock.store, "SQLITE_BUSY_TIMEOUT_MS", 50)
    engine = make_engine(f"sqlite:///{database}")
    try:
        with (
            make_sessionmaker(engine)() as session,
            pytest.raises(PoolTimeoutError, match="busy"),
            writer_lock.writing(session),
        ):
            writer_lock.hold_writer(session)
        # The process's own lock was let go with the attempt: the next one waits only for
        # the file.
        other.release()
        with make_sessionmaker(engine)() as session, writer_lock.writing(session):
            writer_lock.hold_writer(session)
            assert session.info[writer_lock.WRITING] is not None
    finally:
        engine.dispose()
