"""Quality routes: CMM import, dashboards, exports; who may call them; bad queries."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.services.cmm import parse_dfq
from db.session import transaction
from tests.api.conftest import auth, factory_of
from tests.services.store_builder import insert_products, stored_station

N = 6


@pytest.fixture
def stored(client: TestClient, keys: dict[str, str]) -> np.ndarray:
    """Six stored products (SN00000..SN00005) with seeded deviations; the deviations."""
    dev = np.random.default_rng(3).normal(0.0, 0.1, (N, 6, 3))
    with transaction(factory_of(client)) as session:
        station, points, cals = stored_station(session)
        insert_products(session, station, points, cals, dev)
    return dev


def _cmm_csv(dev: np.ndarray, bias: float) -> str:
    from tests.services.station_builder import POINTS

    lines = ["serial,point,x,y,z"]
    for i in range(N):
        for k, p in enumerate(POINTS):
            xyz = np.array(p[2]) + dev[i, k] - bias
            lines.append(f"SN{i:05d},{p[0]}," + ",".join(repr(float(v)) for v in xyz))
    return "\n".join(lines) + "\n"


def test_cmm_import_then_correlation(
    client: TestClient, keys: dict[str, str], stored: np.ndarray
) -> None:
    response = client.post(
        "/api/v1/stations/test_cell/cmm-results?format=csv",
        content=_cmm_csv(stored, 0.25),
        headers={**auth(keys["quality"]), "Content-Type": "text/plain"},
    )
    assert response.status_code == 201, response.text
    assert response.json() == {"products": N, "points": N * 6, "unchanged": 0}
    body = client.get(
        "/api/v1/dashboards/test_cell/correlation", headers=auth(keys["technician"])
    ).json()
    assert body["products"] == N
    assert all(v["mean_deviation_mm"] == pytest.approx(0.25) for v in body["per_vector"])
    assert all(v["correlation"] == pytest.approx(1.0) for v in body["per_vector"])
    assert body["deviation_bins"][2]["count"] == 18  # all in (0.2, 0.3]
    assert body["correlation_bins"][0]["count"] == 18


def test_dashboard_points_and_trend(
    client: TestClient, keys: dict[str, str], stored: np.ndarray
) -> None:
    headers = auth(keys["quality"])
    body = client.get("/api/v1/dashboards/test_cell/points", headers=headers).json()
    assert body["count"] == 6
    assert body["data"][3]["axes"][1]["mean_deviation_mm"] == pytest.approx(stored[:, 3, 1].mean())
    body = client.get(
        "/api/v1/dashboards/test_cell/trend?point=P02&bucket=day"
        "&start=2026-03-01T00:00:00Z&end=2026-03-02T00:00:00Z",
        headers=headers,
    ).json()
    assert [(b["start"], b["n"]) for b in body["data"]] == [("2026-03-01T00:00:00Z", 4)]


def test_exports_round_trip(client: TestClient, keys: dict[str, str], stored: np.ndarray) -> None:
    headers = auth(keys["quality"])
    text = client.get("/api/v1/exports/test_cell/products.csv", headers=headers).text
    rows = list(csv.DictReader(io.StringIO(text)))
    assert len(rows) == N * 6
    assert float(rows[3 * 1 + 0]["dev_x_mm"]) == pytest.approx(stored[0, 3, 0])
    dfq = client.get("/api/v1/exports/test_cell/products.dfq", headers=headers).text
    assert dfq.startswith("K0100 18\n")
    back = parse_dfq(dfq)
    assert len(back) == N * 6
    assert back[9].serial == "SN00001"
    assert back[9].point == "P01"
    from tests.services.station_builder import POINTS

    assert back[9].xyz_mm == pytest.approx(tuple(np.array(POINTS[3][2]) + stored[1, 3]))
    assert back[9].cycle == 1


ROUTES = [
    ("post", "/api/v1/stations/test_cell/cmm-results?format=csv", {"admin", "quality"}),
    ("get", "/api/v1/dashboards/test_cell/points", {"admin", "quality", "technician"}),
    ("get", "/api/v1/dashboards/test_cell/correlation", {"admin", "quality", "technician"}),
    ("get", "/api/v1/dashboards/test_cell/trend?point=A", {"admin", "quality", "technician"}),
    ("get", "/api/v1/exports/test_cell/products.csv", {"admin", "quality"}),
    ("get", "/api/v1/exports/test_cell/products.dfq", {"admin", "quality"}),
]


@pytest.mark.parametrize(("method", "url", "allowed"), ROUTES)
def test_roles(
    client: TestClient,
    keys: dict[str, str],
    stored: np.ndarray,
    method: str,
    url: str,
    allowed: set[str],
) -> None:
    content = _cmm_csv(stored, 0.1) if method == "post" else None
    assert client.request(method, url, content=content).status_code == 401
    for role, key in keys.items():
        response = client.request(
            method, url, content=content, headers={**auth(key), "Content-Type": "text/plain"}
        )
        assert (response.status_code < 400) == (role in allowed), (role, response.text)
        if role not in allowed:
            assert response.status_code == 403


def test_bad_quality_requests(client: TestClient, keys: dict[str, str], stored: np.ndarray) -> None:
    headers = {**auth(keys["quality"]), "Content-Type": "text/plain"}
    response = client.post(
        "/api/v1/stations/test_cell/cmm-results?format=csv",
        content="serial,point,x,y,z\nSN00000,P01,1,nan,3\n",
        headers=headers,
    )
    assert response.status_code == 422
    assert response.json()["field"] == "line 2.y"
    response = client.post(
        "/api/v1/stations/test_cell/cmm-results?format=xls", content="x", headers=headers
    )
    assert response.status_code == 422
    assert response.json()["field"] == "format"
    response = client.get(
        "/api/v1/dashboards/test_cell/points?start=2026-03-02T00:00:00Z&end=2026-03-01T00:00:00Z",
        headers=headers,
    )
    assert response.status_code == 422
    assert response.json()["field"] == "end"
    response = client.get("/api/v1/dashboards/test_cell/points?start=yesterday", headers=headers)
    assert response.status_code == 422
    assert response.json()["field"] == "start"
    response = client.get("/api/v1/dashboards/test_cell/trend?point=P77", headers=headers)
    assert response.status_code == 422
    assert response.json()["field"] == "point"
    response = client.get("/api/v1/dashboards/test_cell/trend", headers=headers)
    assert response.status_code == 422
    assert response.json()["field"] == "point"
    assert client.get("/api/v1/dashboards/ghost/points", headers=headers).status_code == 404
