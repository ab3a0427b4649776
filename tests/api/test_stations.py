"""Stations: import the YAML (admin only), read (every role), bad files refused with the field."""

from __future__ import annotations

import pytest
import yaml
from fastapi.testclient import TestClient

from tests.api.conftest import auth
from tests.services.station_builder import POINTS, station_document, station_yaml

YAML = {"Content-Type": "application/yaml"}


def test_import_and_read_a_station(client: TestClient, keys: dict[str, str], station: str) -> None:
    for role in ("admin", "technician", "quality", "plc"):
        response = client.get(f"/api/v1/stations/{station}", headers=auth(keys[role]))
        assert response.status_code == 200
    body = response.json()
    assert [p["name"] for p in body["points"]] == [p[0] for p in POINTS]
    p01 = body["points"][3]
    assert p01["nominal_mm"] == [300.0, 300.0, 20.0]
    assert p01["tolerance_mm"] == [1.0, 1.0, 1.0]
    assert p01["sensor"] == "flex"
    assert p01["robot_pose"] == [800, 100, 900, 0, 90, 0]
    assert [p["rps_role"] for p in body["points"][:3]] == ["A", "B", "C"]
    assert {s["name"]: s["kind"] for s in body["sensors"]}["flex"] == "flexible"
    listing = client.get("/api/v1/stations", headers=auth(keys["plc"])).json()
    assert listing == {"data": [station], "count": 1}


def test_import_twice_is_409(client: TestClient, keys: dict[str, str], station: str) -> None:
    response = client.post(
        "/api/v1/stations", content=station_yaml(), headers={**auth(keys["admin"]), **YAML}
    )
    assert response.status_code == 409
    assert response.json()["field"] == "name"


@pytest.mark.parametrize("role", ["technician", "quality", "plc"])
def test_only_admin_imports(client: TestClient, keys: dict[str, str], role: str) -> None:
    response = client.post(
        "/api/v1/stations", content=station_yaml(), headers={**auth(keys[role]), **YAML}
    )
    assert response.status_code == 403


def test_import_without_key_is_401(client: TestClient) -> None:
    response = client.post("/api/v1/stations", content=station_yaml(), headers=YAML)
    assert response.status_code == 401
    response = client.post(
        "/api/v1/stations", content=station_yaml(), headers={"X-API-Key": "hvi_nope", **YAML}
    )
    assert response.status_code == 401


def test_bad_station_files_name_the_field(client: TestClient, keys: dict[str, str]) -> None:
    headers = {**auth(keys["admin"]), **YAML}
    doc = station_document()
    doc["points"][3]["sensor"] = "ghost"
    response = client.post("/api/v1/stations", content=yaml.safe_dump(doc), headers=headers)
    assert response.status_code == 422
    assert "ghost" in response.json()["error"]
    doc = station_document()
    doc["sensors"][1]["K"] = [[0, 0, 0], [0, 1, 0], [0, 0, 1]]
    response = client.post("/api/v1/stations", content=yaml.safe_dump(doc), headers=headers)
    assert response.status_code == 422
    assert response.json()["field"] == "sensors[1].K"
    response = client.post("/api/v1/stations", content="a: [b", headers=headers)
    assert response.status_code == 422
    assert response.json()["field"] == "body"
    response = client.post("/api/v1/stations", content=b"\xff\xfe", headers=headers)
    assert response.status_code == 422


def test_unknown_station_is_404(client: TestClient, keys: dict[str, str]) -> None:
    response = client.get("/api/v1/stations/nowhere", headers=auth(keys["quality"]))
    assert response.status_code == 404
    assert response.json()["field"] == "station"
