"""The store unavailable under a running ``hvi serve --workers 2``: every post answers 503
with ``Retry-After`` well within a PLC bridge's timeout, for as long as it lasts; once it
is back the bridge's re-posts store each product exactly once, and what was acknowledged
before stays stored.

SQLite: another process holds the write lock (issue 16: the answers queued behind each
worker's ingest thread, one busy timeout of 5 s each, so a bridge with a 10 s timeout saw
timeouts, not 503s). PostgreSQL: the server unreachable (its connections cut, new ones
refused), through a TCP relay the test cuts and restores.
"""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from typing import Any

import httpx
import pytest
from sqlalchemy import func, select
from sqlalchemy.engine import make_url

from db.models import PointMeasurement, Product
from db.session import make_engine, make_sessionmaker
from tests.services.station_builder import POINTS, readings, seed_store_with_plc_key, truth
from tests.utils.processes import start_serve
from tests.utils.servers import free_port, wait_healthy

#: The PLC bridge's timeout a post (issue 16's bridge).
BRIDGE_TIMEOUT_S = 10.0
#: Each 503 comes well within it: generous for a loaded machine, yet below the 5 s busy
#: timeout a single post used to wait (and far below the 10-40 s of the queued ones).
ANSWER_WITHIN_S = 3.0
#: Concurrent posts a wave, and how long the store stays unavailable.
POSTS = 8
OUTAGE_S = 15.0


@dataclass(frozen=True)
class Answer:
    serial: str
    status: int | str  # the status, or the error when none came ("ReadTimeout")
    retry_after: str | None
    elapsed_s: float


def _body() -> dict[str, Any]:
    return {"station": "test_cell", "cycle": 1, "readings": readings(truth())}


def _post(client: httpx.Client, api: str, key: str, serial: str, body: dict[str, Any]) -> Answer:
    started = time.monotonic()
    try:
        response = client.post(
            f"{api}/products/{serial}/measurements",
            json=body,
            headers={"X-API-Key": key, "Idempotency-Key": f"key-{serial}"},
        )
    except httpx.HTTPError as error:
        return Answer(serial, type(error).__name__, None, time.monotonic() - started)
    return Answer(
        serial, response.status_code, response.headers.get("Retry-After"),
        time.monotonic() - started,
    )  # fmt: skip


def _wave(api: str, key: str, serials: list[str]) -> list[Answer]:
    """``serials`` posted at once, one bridge (a client of its own) each."""
    body = _body()
    clients = [httpx.Client(timeout=BRIDGE_TIMEOUT_S) for _ in serials]
    answers: list[Answer] = []
    start = threading.Barrier(len(serials))

    def bridge(client: httpx.Client, serial: str) -> None:
        start.wait()
        answers.append(_post(client, api, key, serial, body))

    threads = [
        threading.Thread(target=bridge, args=pair) for pair in zip(clients, serials, strict=True)
    ]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for client in clients:
        client.close()
    return sorted(answers, key=lambda a: a.serial)


def _assert_fast_503s(answers: list[Answer]) -> None:
    assert len(answers) == POSTS
    for answer in answers:
        assert answer.status == 503, answer
        assert answer.retry_after is not None and int(answer.retry_after) > 0, answer
        assert answer.elapsed_s < ANSWER_WITHIN_S, answer


def _stored(url: str) -> dict[str, int]:
    """Each stored product's serial and its number of point rows."""
    engine = make_engine(url)
    with make_sessionmaker(engine)() as session:
        rows = session.execute(
            select(Product.serial, func.count(PointMeasurement.id))
            .outerjoin(PointMeasurement, PointMeasurement.product_id == Product.id)
            .group_by(Product.serial)
        )
        counts = {serial: points for serial, points in rows}
        assert session.scalar(select(func.count(Product.id))) == len(counts)
    engine.dispose()
    return counts


@contextmanager
def _serving(url: str) -> Iterator[str]:
    """``hvi serve --workers 2`` over ``url``; its API's URL once it answers health."""
    port = free_port()
    server = start_serve(url, port, workers=2)
    api = f"http://127.0.0.1:{port}/api/v1"
    try:
        wait_healthy(api, timeout_s=180)  # generous: a loaded machine imports slowly
        yield api
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(timeout=60)


def _outage_round(url: str, api: str, key: str, outage: Callable[[], Any]) -> None:
    """One acknowledged product, then two waves of posts during the outage (``outage()``
    starts it and gives back what ends it), then the bridge's re-posts."""
    assert _wave(api, key, ["A0"])[0].status == 201
    serials = [f"B{i}" for i in range(POSTS)]
    end = outage()
    began = time.monotonic()
    try:
        first = _wave(api, key, serials)
        time.sleep(max(0.0, OUTAGE_S / 2 - (time.monotonic() - began)))
        again = _wave(api, key, serials)  # the bridges' retries, the store still out
        time.sleep(max(0.0, OUTAGE_S - (time.monotonic() - began)))
    finally:
        end()
    _assert_fast_503s(first)
    _assert_fast_503s(again)
    # The store is back: each re-post is stored, once; a second re-post is a replay.
    deadline = time.monotonic() + 60
    pending = list(serials)
    while pending:
        answers = _wave(api, key, pending)
        assert {a.status for a in answers} <= {201, 503}, answers
        pending = [a.serial for a in answers if a.status != 201]
        assert time.monotonic() < deadline, answers
        if pending:
            time.sleep(0.5)
    assert {a.status for a in _wave(api, key, serials)} == {201}
    assert _stored(url) == {serial: len(POINTS) for serial in ["A0", *serials]}


class Relay:
    """A TCP relay from a free port of 127.0.0.1 to ``target``: :meth:`cut` closes every
    link and refuses new connections (the server is unreachable), :meth:`restore` listens
    again."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        self.port = free_port()
        self.links: list[socket.socket] = []
        self.lock = threading.Lock()
        self.listener: socket.socket | None = None
        self.restore()

    def restore(self) -> None:
        self.listener = socket.create_server(("127.0.0.1", self.port))
        threading.Thread(target=self._accept, args=(self.listener,), daemon=True).start()

    def cut(self) -> Callable[[], None]:
        """Cut the relay; what restores it."""
        assert self.listener is not None
        self.listener.shutdown(socket.SHUT_RDWR)  # wakes its accept()
        self.listener.close()
        with self.lock:
            links, self.links = self.links, []
        for link in links:
            _close(link)
        return self.restore

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return  # cut
            try:
                upstream = socket.create_connection(self.target)
            except OSError:
                client.close()
                continue
            with self.lock:
                self.links += [client, upstream]
            for source, sink in ((client, upstream), (upstream, client)):
                threading.Thread(target=_pump, args=(source, sink), daemon=True).start()


def _pump(source: socket.socket, sink: socket.socket) -> None:
    try:
        while data := source.recv(65536):
            sink.sendall(data)
    except OSError:
        pass
    finally:
        _close(source)
        _close(sink)


def _close(link: socket.socket) -> None:
    with suppress(OSError):
        link.shutdown(socket.SHUT_RDWR)
    link.close()


@contextmanager
def _outage_of(url: str) -> Iterator[tuple[str, Callable[[], Callable[[], None]]]]:
    """The URL the station is to use and what makes its store unavailable (giving back
    what ends it): on SQLite another process's writer holding the lock, on PostgreSQL the
    server cut off (the station reaches it through a :class:`Relay`)."""
    if url.startswith("sqlite"):
        database = str(make_url(url).database)

        def hold_the_lock() -> Callable[[], None]:
            blocker = sqlite3.connect(database, isolation_level=None, timeout=5)
            blocker.execute("BEGIN IMMEDIATE")  # SQLite's write lock, until it rolls back

            def release() -> None:
                blocker.execute("ROLLBACK")
                blocker.close()

            return release

        yield url, hold_the_lock
        return
    parsed = make_url(url)
    relay = Relay((parsed.host or "127.0.0.1", parsed.port or 5432))
    try:
        yield parsed.set(host="127.0.0.1", port=relay.port).render_as_string(False), relay.cut
    finally:
        if relay.listener is not None:
            relay.cut()


@pytest.mark.timeout(400)
def test_a_store_out_answers_503_within_the_bridges_timeout(migrated_url: str) -> None:
    key = seed_store_with_plc_key(migrated_url)
    with _outage_of(migrated_url) as (served, outage), _serving(served) as api:
        _outage_round(migrated_url, api, key, outage)
