"""MSA studies over REST, on both stores: products posted by the PLC, a Type-1 study of a
master part and a gauge R&R of parts measured again, read back; 422 naming the field,
404 for an unknown station or study."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.engine.msa import gauge_rr, type1_study
from tests.api.conftest import auth
from tests.api.test_products import body, post
from tests.services.station_builder import POINTS, Truth

URL = "/api/v1/stations/test_cell/msa-studies"
FREE = [p[0] for p in POINTS if p[6] is None]  # the points that are not 3-2-1 datums


def _measure(
    client: TestClient, key: str, cell: Truth, serial: str, cycles: int, rng, part_mm: float
) -> dict[str, list[list[float]]]:
    """``serial`` measured ``cycles`` times: a part offset of ``part_mm`` plus 0.01 mm of
    noise a measurement on the free points; the work values the station answered."""
    part = {name: part_mm * np.ones(3) for name in FREE}
    answered: dict[str, list[list[float]]] = {name: [] for name in FREE}
    for cycle in range(1, cycles + 1):
        deviation = {n: tuple(part[n] + rng.normal(0, 0.01, 3)) for n in FREE}
        response = post(client, key, serial, body(cell, cycle=cycle, deviation=deviation))
        assert response.status_code == 201, response.text
        for point in response.json()["points"]:
            if point["point"] in answered:
                answered[point["point"]].append(point["work_mm"])
    return answered


def test_type1_and_grr_studies(client: TestClient, keys: dict[str, str], cell: Truth) -> None:
    rng = np.random.default_rng(4)
    master = _measure(client, keys["plc"], cell, "MASTER", 25, rng, 0.0)
    parts = [_measure(client, keys["plc"], cell, f"PART{i}", 3, rng, 0.3 * i) for i in range(3)]
    quality = auth(keys["quality"])
    reference = {name: [float(v) for v in cell.nominal[name]] for name, *_ in POINTS}
    response = client.post(
        URL,
        json={"study": "type1", "serial": "MASTER", "reference_mm": reference, "note": "PPAP"},
        headers=quality,
    )
    assert response.status_code == 201, response.text
    study = response.json()
    assert study["study"] == "type1" and study["note"] == "PPAP" and study["created_by"]
    assert len(study["product_ids"]) == 25
    vectors = {(v["point"], v["axis"]): v for v in study["vectors"]}
    tolerance = {p[0]: 2 * p[3] for p in POINTS}
    for name in FREE:
        for a, axis in enumerate("xyz"):
            expected = type1_study(
                np.array(master[name])[:, a], reference[name][a], tolerance[name]
            )
            assert vectors[(name, axis)]["cg"] == pytest.approx(expected.cg, rel=1e-9)
            assert vectors[(name, axis)]["cgk"] == pytest.approx(expected.cgk, rel=1e-9)
    assert vectors[("B", "x")]["datum"] is True and vectors[("B", "x")]["verdict"] is None
    assert study["counts"]["datum"] == 6
    assert study["verdict"] in ("capable", "not capable")

    response = client.post(
        URL, json={"study": "grr", "serials": ["PART0", "PART1", "PART2"]}, headers=quality
    )
    assert response.status_code == 201, response.text
    grr = response.json()
    assert [len(row) for row in grr["product_ids"]] == [3, 3, 3]
    vectors = {(v["point"], v["axis"]): v for v in grr["vectors"]}
    for name in FREE:
        for a, axis in enumerate("xyz"):
            table = np.array([np.array(part[name])[:, a] for part in parts])
            expected = gauge_rr(table, tolerance[name])
            v = vectors[(name, axis)]
            assert v["ev_mm"] == pytest.approx(expected.ev_mm, rel=1e-9)
            assert v["pv_mm"] == pytest.approx(expected.pv_mm, rel=1e-9)
            assert v["ndc"] == expected.ndc and v["verdict"] == expected.verdict
            # 0.3 mm between parts against 0.01 mm repeatability: many categories.
            assert v["ndc"] >= 5
    percents = [v["grr_percent_tolerance"] for v in grr["vectors"] if v["verdict"]]
    assert percents == sorted(percents, reverse=True)

    read = client.get(f"{URL}/{grr['id']}", headers=auth(keys["technician"]))
    assert read.status_code == 200 and read.json() == grr
    listing = client.get(URL, headers=quality).json()
    assert listing["count"] == 2
    assert [s["id"] for s in listing["data"]] == [grr["id"], study["id"]]
    assert "vectors" not in listing["data"][0]


@pytest.mark.parametrize(
    ("payload", "field"),
    [
        ({"study": "type3"}, "study"),
        ({"study": "grr", "serials": ["PART0"]}, "serials"),
        ({"study": "grr", "serials": ["PART0", "NOPE"]}, "serials[1]"),
        ({"study": "type1", "serial": "PART0", "reference_mm": {}}, "serial"),
        ({"study": "grr", "serials": ["PART0", "PART1"], "tolerance_mm": 0}, "tolerance_mm"),
        ({"study": "grr", "serials": ["PART0", "PART1"], "extra": 1}, "extra"),
        ({"study": "grr", "serials": ["PART0", "PART1"], "points": ["ZZ"]}, "points[0]"),
    ],
)
def test_bad_studies_answer_422_with_the_field(
    client: TestClient, keys: dict[str, str], cell: Truth, payload: dict[str, Any], field: str
) -> None:
    rng = np.random.default_rng(1)
    for i in range(2):
        _measure(client, keys["plc"], cell, f"PART{i}", 2, rng, 0.1 * i)
    response = client.post(URL, json=payload, headers=auth(keys["quality"]))
    assert response.status_code == 422, response.text
    assert response.json()["field"] == field


def test_unknown_station_or_study_answer_404(
    client: TestClient, keys: dict[str, str], station: str
) -> None:
    quality = auth(keys["quality"])
    response = client.get(f"{URL}/99", headers=quality)
    assert response.status_code == 404 and response.json()["field"] == "msa_study"
    response = client.get("/api/v1/stations/nowhere/msa-studies", headers=quality)
    assert response.status_code == 404 and response.json()["field"] == "station"
