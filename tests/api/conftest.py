"""Fixtures of the API tests: a key per role, the synthetic station, its true calibrations."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from backend.services import calibrations
from backend.services.keys import ROLES, create_key
from backend.services.stations import get_sensor, get_station
from db.session import transaction
from tests.services.station_builder import FLEXIBLE, STATIONARY, Truth, station_yaml, truth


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
        st = get_station(session, station)
        for name in (FLEXIBLE, *STATIONARY):
            sensor = get_sensor(session, st.id, name)
            cal = calibrations.record_calibration(
                session,
                sensor,
                poses[name].tolist(),
                inputs={},
                result={},
                residuals=[],
                residual_rms=None,
                warnings=[],
                who="test",
            )
            calibrations.activate(session, cal.id, "test", "ground truth")
    return t
