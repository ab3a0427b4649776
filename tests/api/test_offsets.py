"""Offset sets: Eq. 24 from ingested products and their CMM results, activation, Eq. 25."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

from tests.api.conftest import auth
from tests.api.test_products import body, post
from tests.services.station_builder import POINTS, Truth

BIAS = {p[0]: np.array([0.1 * k, -0.05 * k, 0.2]) for k, p in enumerate(POINTS)}


def _measure_and_cmm(client: TestClient, keys: dict[str, str], cell: Truth) -> list[str]:
    rng = np.random.default_rng(11)
    serials = []
    lines = ["serial,point,x,y,z"]
    for i in range(3):
        deviation = {p[0]: tuple(rng.normal(0, 0.2, 3)) for p in POINTS if p[6] is None}
        serial = f"OFS{i}"
        answer = post(client, keys["plc"], serial, body(cell, deviation=deviation)).json()
        for point in answer["points"]:
            true_position = np.array(point["work_mm"]) + BIAS[point["point"]]
            lines.append(
                f"{serial},{point['point']}," + ",".join(repr(float(v)) for v in true_position)
            )
        serials.append(serial)
    response = client.post(
        "/api/v1/stations/test_cell/cmm-results?format=csv",
        content="\n".join(lines),
        headers={**auth(keys["quality"]), "Content-Type": "text/plain"},
    )
    assert response.status_code == 201, response.text
    return serials


def test_compute_activate_and_compensate(
    client: TestClient, keys: dict[str, str], cell: Truth
) -> None:
    serials = _measure_and_cmm(client, keys, cell)
    quality = auth(keys["quality"])
    response = client.post(
        "/api/v1/stations/test_cell/offset-sets",
        json={"serials": serials, "note": "install"},
        headers=quality,
    )
    assert response.status_code == 201, response.text
    offset_set = response.json()
    for name, *_ in POINTS:
        assert offset_set["offsets_mm"][name] == pytest.approx(BIAS[name], abs=1e-9)
    assert offset_set["active"] is False
    event = client.post(
        f"/api/v1/offset-sets/{offset_set['id']}/activate", json={"why": "install"}, headers=quality
    )
    assert event.status_code == 200
    assert event.json()["previous_id"] is None
    listing = client.get("/api/v1/stations/test_cell/offset-sets", headers=quality).json()
    assert listing["active_id"] == offset_set["id"]
    answer = post(client, keys["plc"], "AFTER", body(cell)).json()
    assert answer["offset_set_id"] == offset_set["id"]
    p01 = next(p for p in answer["points"] if p["point"] == "P01")
    assert p01["deviation_mm"] == pytest.approx(np.array([0.3, -0.2, 0.1]) + BIAS["P01"], abs=1e-6)
    again = client.post(
        f"/api/v1/offset-sets/{offset_set['id']}/activate", json={"why": "x"}, headers=quality
    )
    assert again.status_code == 409


def test_offset_refusals(client: TestClient, keys: dict[str, str], cell: Truth) -> None:
    quality = auth(keys["quality"])
    post(client, keys["plc"], "NOCMM", body(cell))
    url = "/api/v1/stations/test_cell/offset-sets"
    response = client.post(url, json={"serials": ["NOCMM"]}, headers=quality)
    assert response.status_code == 422
    assert "no CMM result" in response.json()["error"]
    response = client.post(url, json={"serials": ["GHOST"]}, headers=quality)
    assert (response.status_code, response.json()["field"]) == (422, "serials[0]")
    response = client.post(url, json={}, headers=quality)
    assert (response.status_code, response.json()["field"]) == (422, "product_ids")
    response = client.post(url, json={"serials": ["NOCMM"], "x": 1}, headers=quality)
    assert (response.status_code, response.json()["field"]) == (422, "x")
    assert client.get("/api/v1/offset-sets/12345", headers=quality).status_code == 404
    for role in ("technician", "plc"):
        assert (
            client.post(url, json={"serials": ["NOCMM"]}, headers=auth(keys[role])).status_code
            == 403
        )
    assert client.post(url, json={"serials": ["NOCMM"]}).status_code == 401
