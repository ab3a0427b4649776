"""The server killed with SIGKILL in the middle of a stream of posts, then restarted.

Every product the server acknowledged (201) must be stored whole (all its points), no
product may be stored half, and the PLC's retries with the same Idempotency-Key must
then store each unacknowledged product exactly once.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from typing import Any

import httpx
from sqlalchemy import func, select

from db.models import PointMeasurement, Product
from db.session import make_engine, make_sessionmaker
from tests.services.station_builder import POINTS, readings, seed_store_with_plc_key, truth
from tests.utils.servers import free_port, wait_healthy


def _start(url: str, port: int) -> subprocess.Popen[bytes]:
    env = {**os.environ, "DATABASE_URL": url}
    process = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "backend.api.main:create_app", "--factory",
         "--port", str(port), "--log-level", "warning"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        # Generous: a loaded machine is slow to import the app.
        wait_healthy(f"http://127.0.0.1:{port}/api/v1", timeout_s=180)
    except RuntimeError as error:
        process.kill()
        raise RuntimeError("the server did not start") from error
    return process


def test_sigkill_mid_stream_loses_no_acknowledged_product(migrated_url: str) -> None:
    url = migrated_url
    key = seed_store_with_plc_key(url)
    port = free_port()
    server = _start(url, port)
    payload: dict[str, Any] = {"station": "test_cell", "readings": readings(truth())}
    acknowledged: list[str] = []
    sent: list[str] = []
    stop = threading.Event()

    def stream() -> None:
        with httpx.Client(timeout=5) as client:
            for i in range(10_000):
                if stop.is_set():
                    return
                serial = f"K{i:05d}"
                sent.append(serial)
                try:
                    response = client.post(
                        f"http://127.0.0.1:{port}/api/v1/products/{serial}/measurements",
                        json={**payload, "cycle": 1},
                        headers={"X-API-Key": key, "Idempotency-Key": serial},
                    )
                except httpx.HTTPError:
                    return  # the server is gone
                if response.status_code == 201:
                    acknowledged.append(serial)

    thread = threading.Thread(target=stream)
    thread.start()
    deadline = time.monotonic() + 60
    while len(acknowledged) < 15 and time.monotonic() < deadline and thread.is_alive():
        time.sleep(0.01)
    os.kill(server.pid, signal.SIGKILL)
    server.wait()
    stop.set()
    thread.join()
    assert len(acknowledged) >= 15

    server = _start(url, port)
    try:
        engine = make_engine(url)
        with make_sessionmaker(engine)() as session:
            counts = dict(
                session.execute(
                    select(Product.serial, func.count(PointMeasurement.id))
                    .join(PointMeasurement, PointMeasurement.product_id == Product.id)
                    .group_by(Product.serial)
                ).all()
            )
            products = session.scalar(select(func.count(Product.id)))
        assert all(counts.get(serial) == len(POINTS) for serial in acknowledged)
        assert products == len(counts)  # no product without its points
        assert set(counts.values()) == {len(POINTS)}  # none half
        # The PLC retries what was not acknowledged, with the same keys.
        with httpx.Client(timeout=5) as client:
            for serial in sent:
                response = client.post(
                    f"http://127.0.0.1:{port}/api/v1/products/{serial}/measurements",
                    json={**payload, "cycle": 1},
                    headers={"X-API-Key": key, "Idempotency-Key": serial},
                )
                assert response.status_code == 201
        with make_sessionmaker(engine)() as session:
            assert session.scalar(select(func.count(Product.id))) == len(sent)
            assert session.scalar(select(func.count(PointMeasurement.id))) == len(sent) * len(
                POINTS
            )
        engine.dispose()
    finally:
        server.kill()
        server.wait()
