"""Bad input and a failing store: 413, NaN/inf refused with the field, 503 with Retry-After."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.engine import make_url

import db.session
from backend.api.main import create_app
from backend.settings import Settings
from tests.api.conftest import auth
from tests.services.station_builder import station_yaml


def test_body_over_the_limit_is_413(settings: Settings, keys: dict[str, str]) -> None:
    small = settings.model_copy(update={"max_body_bytes": 2000})
    app = create_app(small)
    headers = {**auth(keys["admin"]), "Content-Type": "application/yaml"}
    with TestClient(app) as client:
        response = client.post("/api/v1/stations", content=station_yaml(), headers=headers)
        assert response.status_code == 413
        assert response.json()["field"] == "body"

        def chunks() -> Iterator[bytes]:  # no Content-Length: counted as it streams
            text = station_yaml().encode()
            for i in range(0, len(text), 500):
                yield text[i : i + 500]

        response = client.post("/api/v1/stations", content=chunks(), headers=headers)
        assert response.status_code == 413
    app.state.engine.dispose()


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_nan_and_infinities_are_refused_with_their_field(
    client: TestClient, keys: dict[str, str], token: str
) -> None:
    body = '{"why": "x", "extra": {"values": [1.0, ' + token + "]}}"
    response = client.post(
        "/api/v1/calibrations/1/activate",
        content=body,
        headers={**auth(keys["technician"]), "Content-Type": "application/json"},
    )
    assert response.status_code == 422
    assert response.json()["field"] == "extra.values[1]"


def test_malformed_json_is_422(client: TestClient, keys: dict[str, str]) -> None:
    response = client.post(
        "/api/v1/calibrations/1/activate",
        content='{"why": ',
        headers={**auth(keys["technician"]), "Content-Type": "application/json"},
    )
    assert response.status_code == 422


def test_unreachable_database_is_503_with_retry_after() -> None:
    settings = Settings(DATABASE_URL="postgresql+psycopg://nobody@127.0.0.1:1/none")  # type: ignore[call-arg]
    app = create_app(settings)
    with TestClient(app) as client:
        response = client.post(
            "/api/v1/stations",
            content=station_yaml(),
            headers={"X-API-Key": "hvi_x_y", "Content-Type": "application/yaml"},
        )
        assert response.status_code == 503
        assert response.headers["Retry-After"]
        response = client.get("/api/v1/stations", headers={"X-API-Key": "hvi_x_y"})
        assert response.status_code == 503
    app.state.engine.dispose()


@pytest.mark.sqlite_only
def test_locked_sqlite_is_503_with_retry_after(
    client: TestClient, keys: dict[str, str], settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every writer answers 503 while another process holds SQLite's lock (the first after
    its wait, the others at once: the gate is closed); readers answer; once the lock is
    let go the next write gets in."""
    monkeypatch.setattr(db.session, "SERVER_BUSY_TIMEOUT_MS", 50)
    app = create_app(settings)
    gate = db.session.gate_of(app.state.engine)
    assert gate is not None
    blocker = sqlite3.connect(str(make_url(settings.database_url).database), timeout=0.05)
    blocker.execute("BEGIN EXCLUSIVE")  # another process holds the write lock
    headers = {**auth(keys["admin"]), "Content-Type": "application/yaml"}
    try:
        with TestClient(app) as locked:
            for _ in range(2):
                response = locked.post("/api/v1/stations", content=station_yaml(), headers=headers)
                assert response.status_code == 503
                assert response.headers["Retry-After"]
                assert gate.closed
            listed = locked.get("/api/v1/stations", headers=auth(keys["admin"]))
            assert listed.status_code == 200 and listed.json()["count"] == 0
            blocker.rollback()
            response = locked.post("/api/v1/stations", content=station_yaml(), headers=headers)
            assert response.status_code == 201, response.text
            assert not gate.closed
    finally:
        blocker.rollback()
        blocker.close()
        app.state.engine.dispose()
