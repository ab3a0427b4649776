"""The OpenAPI document fuzzed with schemathesis: no request gets a 500.

The store holds the synthetic station with active calibrations, so generated requests
reach the routes' logic, not only the 404 of an empty store. Each operation is called
with a key of a role it admits (the PLC's for ingest, the admin's elsewhere).
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings

from backend.api.main import create_app
from backend.services.keys import create_key
from backend.services.stations import get_station
from backend.settings import Settings
from db.migrate import upgrade
from db.session import transaction
from tests.services.station_builder import station_yaml
from tests.utils.seed import put_all_in_force

_DIR = Path(tempfile.mkdtemp(prefix="hvi-fuzz-"))
URL = f"sqlite:///{_DIR / 'fuzz.db'}"
APP = create_app(Settings(DATABASE_URL=URL, max_body_bytes=256 * 1024))  # type: ignore[call-arg]
schema = schemathesis.openapi.from_asgi("/api/v1/openapi.json", APP)
KEYS: dict[str, str] = {}


@pytest.fixture(scope="module", autouse=True)
def seeded_store() -> Iterator[None]:
    upgrade(URL)
    with transaction(APP.state.sessionmaker) as session:
        KEYS.update({role: create_key(session, role)[1] for role in ("admin", "plc")})
    with TestClient(APP) as client:
        response = client.post(
            "/api/v1/stations",
            content=station_yaml(),
            headers={"X-API-Key": KEYS["admin"], "Content-Type": "application/yaml"},
        )
        assert response.status_code == 201
    with transaction(APP.state.sessionmaker) as session:
        station_id = get_station(session, "test_cell").id
        put_all_in_force(session, station_id, lambda _: np.eye(4), who="fuzz", reason="seed")
    yield
    APP.state.engine.dispose()


@schema.parametrize()
@settings(
    max_examples=10,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
def test_no_server_errors(case: Any) -> None:
    role = "plc" if case.path.endswith("/measurements") else "admin"
    response = case.call(headers={"X-API-Key": KEYS[role]})
    assert response.status_code < 500, (case.method, case.path, response.text)
