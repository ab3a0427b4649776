"""Fixtures of the API tests: a key per role, the synthetic station, its true calibrations."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from backend.services.keys import ROLES, create_key
from db.session import transaction
from tests.services.station_builder import FLEXIBLE, STATIONARY, Truth, station_yaml, truth
from tests.utils.seed import put_in_force


def factory_of(client: TestClient) -> sessionmaker[Session]:
    app: Any = client.app
    factory: sessionmaker[Session] = app.state.sessionmaker
    return factory


@pytest.fixture
def keys(client: TestClient) -> dict[str, str]:
    """One API key per role."""
    with transaction(factory_of(client)) as session:
        return {role: create_key(session, role)[1] for role in ROLES}


def auth(key: str) -> dict[str, str]:
    return {"X-API-Key": key}


@pytest.fixture
def station(client: TestClient, keys: dict[str, str]) -> str:
    """The synthetic station imported through the API; its name."""
    response = client.post(
        "/api/v1/stations",
        content=station_yaml(),
        headers={**auth(keys["admin"]), "Content-Type": "application/yaml"},
    )
    assert response.status_code == 201, response.text
    return str(response.json()["name"])


@pytest.fixture
def cell(client: TestClient, station: str) -> Truth:
    """The station with its true calibrations recorded and active; the truth."""
    t = truth()
    poses = {FLEXIBLE: t.T_flange_sensor, **t.T_base_sensor}
    with transaction(factory_of(client)) as session:
        for name in (FLEXIBLE, *STATIONARY):
            put_in_force(session, station, name, poses[name], who="test", reason="ground truth")
    return t
