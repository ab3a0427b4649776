"""No input answers 5xx: the probe's bad inputs (issue 16), each 422 (or 413) naming its
field, on both stores; and absurd values refused with the ranges of docs/api.md.

Each table row is one input a black-box probe sent to a running station; before this
file each answered 500, or was stored (201) when it should have been refused.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from db.models import CmmResult, Product, Station
from db.session import transaction
from tests.api.conftest import auth, factory_of
from tests.services.station_builder import POINTS, Truth, readings, station_yaml
from tests.services.store_builder import insert_products, stored_station

INGEST = "/api/v1/products/{serial}/measurements"
FLEX = next(i for i, p in enumerate(POINTS) if p[5] is not None)  # a flexible point's index


def _body(cell: Truth) -> dict[str, Any]:
    return {
        "station": "test_cell",
        "cycle": 1,
        "measured_at": "2026-03-01T08:00:00Z",
        "readings": readings(cell),
    }


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    """A change of the body: ``path`` (``readings.3.p_sensor_mm.0``) set to ``value``."""

    def change(body: dict[str, Any]) -> None:
        *parents, last = [int(p) if p.isdigit() else p for p in path.split(".")]
        target: Any = body
        for part in parents:
            target = target[part]
        target[last] = value

    return change


def _deep(depth: int) -> str:
    return "[" * depth + "]" * depth


#: (change of a good body, the field the 422 names). Every row was a 500 or a 201.
INGEST_CASES = {
    "year 1 with an offset": (_set("measured_at", "0001-01-01T00:00:00+05:00"), "measured_at"),
    "year 9999 with an offset": (_set("measured_at", "9999-12-31T23:00:00-05:00"), "measured_at"),
    "before 2000": (_set("measured_at", "1999-12-31T23:59:59Z"), "measured_at"),
    "two days ahead": (
        _set("measured_at", (datetime.now(UTC) + timedelta(days=2)).isoformat()),
        "measured_at",
    ),
    "a number of seconds": (_set("measured_at", -62135596801), "measured_at"),
    "cycle true": (_set("cycle", True), "cycle"),
    "cycle as text": (_set("cycle", "7"), "cycle"),
    "cycle 7.0": (_set("cycle", 7.0), "cycle"),
    "reading 1e308": (_set("readings.3.p_sensor_mm.0", 1e308), "readings[3].p_sensor_mm[0]"),
    "reading -1e308": (_set("readings.4.p_sensor_mm.2", -1e308), "readings[4].p_sensor_mm[2]"),
    "reading past 10 m": (_set("readings.0.p_sensor_mm.1", 10_000.5), "readings[0].p_sensor_mm[1]"),
    "reading as text": (_set("readings.0.p_sensor_mm.1", "1.5"), "readings[0].p_sensor_mm[1]"),
    "reading true": (_set("readings.0.p_sensor_mm.1", True), "readings[0].p_sensor_mm[1]"),
    "flange 1e308": (
        _set(f"readings.{FLEX}.T_base_flange.0.3", 1e308),
        f"readings[{FLEX}].T_base_flange",
    ),
}


@pytest.mark.parametrize("case", INGEST_CASES, ids=list(INGEST_CASES))
def test_ingest_refuses_with_the_field(
    client: TestClient, keys: dict[str, str], cell: Truth, case: str
) -> None:
    change, field = INGEST_CASES[case]
    body = copy.deepcopy(_body(cell))
    change(body)
    response = client.post(INGEST.format(serial="SN1"), json=body, headers=auth(keys["plc"]))
    assert response.status_code == 422, response.text
    assert response.json()["field"].startswith(field)
    with transaction(factory_of(client)) as session:
        assert session.scalar(select(func.count()).select_from(Product)) == 0


@pytest.mark.parametrize("measured_at", ["2000-01-01T00:00:00Z", "2000-01-01T05:00:00+05:00", None])
def test_ingest_takes_the_edges_of_the_range(
    client: TestClient, keys: dict[str, str], cell: Truth, measured_at: str | None
) -> None:
    body = {**_body(cell), "measured_at": measured_at}
    response = client.post(INGEST.format(serial="SN1"), json=body, headers=auth(keys["plc"]))
    assert response.status_code == 201, response.text
    if measured_at is not None:
        assert response.json()["measured_at"] == "2000-01-01T00:00:00+00:00"


@pytest.mark.parametrize("depth", [1_000, 100_000])
def test_json_nested_deep_on_ingest_is_422_body(
    client: TestClient, keys: dict[str, str], cell: Truth, depth: int
) -> None:
    response = client.post(
        INGEST.format(serial="SN1"),
        content='{"station": "test_cell", "cycle": 1, "readings": ' + _deep(depth) + "}",
        headers={**auth(keys["plc"]), "Content-Type": "application/json"},
    )
    assert response.status_code == 422, response.text
    assert response.json()["field"] == "body"


#: Routes that read a JSON body FastAPI parses (its 400 ``{"detail"}`` before), a role each.
JSON_ROUTES = [
    ("/api/v1/calibrations/1/activate", "technician"),
    ("/api/v1/stations/test_cell/calibration-sessions", "technician"),
    ("/api/v1/stations/test_cell/offset-sets", "quality"),
    ("/api/v1/cell/move", "technician"),
]


@pytest.mark.parametrize(("url", "role"), JSON_ROUTES)
def test_json_nested_deep_elsewhere_is_422_body(
    client: TestClient, keys: dict[str, str], url: str, role: str
) -> None:
    response = client.post(
        url,
        content='{"why": ' + _deep(5_000) + "}",
        headers={**auth(keys[role]), "Content-Type": "application/json"},
    )
    assert response.status_code == 422, response.text
    assert set(response.json()) == {"error", "field"}
    assert response.json()["field"] == "body"


def test_refusals_of_keys_have_the_error_shape(client: TestClient, keys: dict[str, str]) -> None:
    none = client.get("/api/v1/stations")
    assert none.status_code == 401
    assert none.json()["field"] == "X-API-Key" and none.json()["error"]
    wrong = client.post("/api/v1/stations", content="x", headers=auth(keys["plc"]))
    assert wrong.status_code == 403
    assert wrong.json()["field"] == "X-API-Key" and "plc" in wrong.json()["error"]
    unknown = client.get("/api/v1/no-such-route")
    assert (unknown.status_code, unknown.json()["field"]) == (404, "path")


#: The ten reads of a time range: dashboards and exports (query without the range).
READS = [
    "/api/v1/dashboards/test_cell/points?",
    "/api/v1/dashboards/test_cell/correlation?",
    "/api/v1/dashboards/test_cell/trend?point=P01&",
    "/api/v1/dashboards/test_cell/window?",
    "/api/v1/dashboards/test_cell/products?",
    "/api/v1/dashboards/test_cell/overview?",
    "/api/v1/dashboards/test_cell/individuals?point=P01&",
    "/api/v1/dashboards/test_cell/vector?point=P01&",
    "/api/v1/exports/test_cell/products.csv?",
    "/api/v1/exports/test_cell/products.dfq?",
]
BOUNDS = [
    ("start", "0001-01-01T00:00:00+05:00"),
    ("end", "9999-12-31T23:00:00-05:00"),
    ("start", "1969-12-31T23:59:59Z"),
    ("end", "2100-01-01T00:00:00Z"),
    ("start", "1700000000"),
]


@pytest.fixture
def stored(client: TestClient) -> None:
    """Three stored products (SN00000..SN00002) on the test cell, deviations seeded."""
    deviations = np.random.default_rng(16).normal(0.0, 0.1, (3, len(POINTS), 3))
    with transaction(factory_of(client)) as session:
        station, points, calibrations = stored_station(session)
        insert_products(session, station, points, calibrations, deviations)


@pytest.mark.parametrize("read", READS)
def test_reads_refuse_absurd_bounds_with_the_field(
    client: TestClient, keys: dict[str, str], stored: None, read: str
) -> None:
    headers = auth(keys["quality"])
    plain = client.get(read + "start=2026-01-01T00:00:00%2B05:00", headers=headers)
    assert plain.status_code == 200, plain.text
    for field, value in BOUNDS:
        response = client.get(read + f"{field}={value.replace('+', '%2B')}", headers=headers)
        assert response.status_code == 422, (field, value, response.text)
        assert response.json()["field"] == field


def _csv(*lines: str) -> str:
    return "\n".join(["serial,point,x,y,z,cycle", *lines]) + "\n"


GOOD_ROW = "SN00000,P01,300.0,300.0,20.0,"
#: (format, file, status, field). Each was a 500, or 16 s of work before a refusal.
CMM_CASES = {
    "value 1e308": ("csv", _csv("SN00000,P01,1e308,300.0,20.0,"), 422, "line 2.x"),
    "value past 10 m": ("csv", _csv("SN00000,P01,300.0,-10000.5,20.0,"), 422, "line 2.y"),
    "bare CR in a field": ("csv", _csv(GOOD_ROW, "SN00000,P0\r2,650.0,420.0,35.0,"), 422, "line"),
    "a field over 128 KiB": ("csv", _csv(GOOD_ROW, f"SN00000,{'P' * 140_000},1,2,3,"), 422, "line"),
    "cycle of a superscript two": ("csv", _csv(f"{GOOD_ROW}\u00b2"), 422, "line 2.cycle"),
    "a million lines (30 MB: over 8 MiB)": ("csv", _csv(*[GOOD_ROW] * 1_000_000), 413, "body"),
    "100,001 short lines": ("csv", _csv(*["a,b"] * 100_001), 413, "body"),
    "DFQ value 1e308": (
        "dfq",
        "K0100 1\nK2002/1 P01.x\nK2002/2 P01.y\nK2002/3 P01.z\n"
        "K0001/1 1e308\nK0001/2 300\nK0001/3 20\nK0014 SN00000\n",
        422,
        "line 5",
    ),
    "DFQ cycle of a superscript two": (
        "dfq",
        "K0100 1\nK2002/1 P01.x\nK2002/2 P01.y\nK2002/3 P01.z\n"
        "K0001/1 300\nK0001/2 300\nK0001/3 20\nK0014 SN00000\nK0006 \u00b2\n",
        422,
        "line 9",
    ),
}


@pytest.mark.parametrize("case", CMM_CASES, ids=list(CMM_CASES))
def test_cmm_import_refuses_with_the_field(
    client: TestClient, keys: dict[str, str], stored: None, case: str
) -> None:
    kind, text, status, field = CMM_CASES[case]
    response = client.post(
        f"/api/v1/stations/test_cell/cmm-results?format={kind}",
        content=text.encode(),
        headers={**auth(keys["quality"]), "Content-Type": "text/plain"},
    )
    assert response.status_code == status, response.text
    assert response.json()["field"].startswith(field)
    with transaction(factory_of(client)) as session:
        assert session.scalar(select(func.count()).select_from(CmmResult)) == 0


def _nested_yaml(depth: int) -> str:
    return station_yaml() + "extra: " + "[" * depth + "]" * depth + "\n"


def _renamed(name: str) -> str:
    return station_yaml().replace("name: test_cell", f"name: {json.dumps(name)}", 1)


def _aliases() -> str:
    lines = ["a0: &a0 [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 8)]
    return station_yaml() + "\n".join(lines) + "\n"


#: (station text, the field the 422 names).
YAML_CASES = {
    "nested 10,000 deep": (_nested_yaml(10_000), "body"),
    "nested 30 deep": (_nested_yaml(30), "body"),
    "aliases of 10^8 values": (_aliases(), "body"),
    "over 1 MiB": (station_yaml() + "# " + "x" * (1 << 20) + "\n", "body"),
    "a name of 10,000 characters": (_renamed("n" * 10_000), "name"),
    "an empty name": (_renamed(""), "name"),
}


@pytest.mark.parametrize("case", YAML_CASES, ids=list(YAML_CASES))
def test_station_yaml_refused_with_the_field(
    client: TestClient, keys: dict[str, str], case: str
) -> None:
    text, field = YAML_CASES[case]
    response = client.post(
        "/api/v1/stations",
        content=text.encode(),
        headers={**auth(keys["admin"]), "Content-Type": "application/yaml"},
    )
    assert response.status_code == 422, response.text
    assert response.json()["field"] == field
    with transaction(factory_of(client)) as session:
        assert session.scalar(select(func.count()).select_from(Station)) == 0


def test_the_document_lists_the_refusals(client: TestClient) -> None:
    """Each operation lists 401 and 403 where a key is needed, 413 where it reads a body,
    503 everywhere, each with the ``{"error", "field"}`` body (health's 503 is its own
    report of the store)."""
    document = client.get("/api/v1/openapi.json").json()
    message = {"$ref": "#/components/schemas/Message"}
    assert set(document["components"]["schemas"]["Message"]["required"]) == {"error", "field"}
    checked = 0
    for path, item in document["paths"].items():
        for method, operation in item.items():
            expected = {"503"}
            if operation.get("security"):
                expected |= {"401", "403"}
            if "requestBody" in operation:
                expected |= {"413", "422"}
            assert expected <= set(operation["responses"]), (method, path)
            for status in expected - ({"503"} if path == "/api/v1/health" else set()):
                schema = operation["responses"][status]["content"]["application/json"]["schema"]
                assert schema == message, (method, path, status)
            checked += 1
    assert checked >= 47
    health = document["paths"]["/api/v1/health"]["get"]
    assert not health.get("security") and "401" not in health["responses"]


def test_stored_times_are_answered_with_their_offset(
    client: TestClient, keys: dict[str, str], cell: Truth
) -> None:
    headers = auth(keys["quality"])
    history = client.get("/api/v1/stations/test_cell/sensors/flex/calibrations", headers=headers)
    assert history.status_code == 200, history.text
    stamps = [c["created_at"] for c in history.json()["calibrations"]]
    stamps += [e["at"] for e in history.json()["events"]]
    calibration = client.get(
        f"/api/v1/calibrations/{history.json()['calibrations'][0]['id']}", headers=headers
    )
    stamps.append(calibration.json()["created_at"])
    assert stamps and all(datetime.fromisoformat(s).utcoffset() == timedelta(0) for s in stamps)
    assert all(s.endswith(("+00:00", "Z")) for s in stamps)


@pytest.mark.parametrize(("role", "status"), [("technician", 200), ("quality", 200), ("plc", 403)])
def test_dashboard_sign_in_admits_the_readers(
    client: TestClient, keys: dict[str, str], role: str, status: int
) -> None:
    response = client.get("/api/v1/dashboards/me", headers=auth(keys[role]))
    assert response.status_code == status
    if status == 200:
        assert response.json()["role"] == role
