"""The drift check routes: the PLC bridge posts a check from the plan's scans, reads the
trend, a technician applies the proposed update; bad input is a 422 naming its field.

The store holds the paper cell with a robot model in force (tests/utils/drift.py); the
scans are noise-free scans of that model warmed.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.services.stations import get_station
from db.session import transaction
from tests.api.conftest import auth, factory_of
from tests.utils.drift import GROWTH, IN_FORCE, STATION, commission_robot, scans_at, warmed

URL = f"/api/v1/stations/{STATION.name}/drift-checks"


@pytest.fixture
def paper(client: TestClient, keys: dict[str, str]) -> int:
    """The paper cell with a robot calibration and its model in force; the model's id."""
    from backend.services.stations import import_station, spec_from_config

    with transaction(factory_of(client)) as session:
        station_id = import_station(session, spec_from_config(STATION)).id
        model_id = commission_robot(session, STATION.name, IN_FORCE)
        assert get_station(session, STATION.name).id == station_id
        return model_id


def _scans(client: TestClient, key: str) -> list[dict[str, Any]]:
    plan = client.get(f"{URL}/plan", headers=auth(key))
    assert plan.status_code == 200, plan.text
    body = plan.json()
    scans = scans_at(warmed(IN_FORCE), np.asarray(body["joints_deg"]), body["spheres"])
    return [
        {
            "sphere": s.sphere,
            "joints_deg": list(s.joints_deg),
            "centre_mm": list(s.centre_sensor_mm),
        }
        for s in scans
    ]


def test_the_plc_checks_and_a_technician_applies(
    client: TestClient, keys: dict[str, str], paper: int
) -> None:
    plc, tech = auth(keys["plc"]), auth(keys["technician"])
    plan = client.get(f"{URL}/plan", headers=plc).json()
    assert plan["robot_model_id"] == paper and len(plan["joints_deg"]) == 10
    assert plan["dropped"] == [] and plan["condition_number"] < 100
    answer = client.post(URL, json={"scans": _scans(client, keys["plc"])}, headers=plc)
    assert answer.status_code == 201, answer.text
    check = answer.json()
    assert check["verdict"] == "out" and check["plausible"] and not check["applied"]
    assert check["estimate"]["growth"] == pytest.approx(GROWTH * 1e6, abs=1e-3)
    assert check["result"]["residual_max_after_mm"] < 1e-6
    assert len(check["result"]["residuals_mm"]) == 10
    assert check["created_by"].startswith("plc")
    applied = client.post(f"{URL}/{check['id']}/apply", json={"why": "warm shop"}, headers=tech)
    assert applied.status_code == 200, applied.text
    assert applied.json()["applied"] and applied.json()["applied_robot_model_id"] != paper
    trend = client.get(URL, headers=auth(keys["quality"])).json()
    assert trend["count"] == 1 and trend["data"][0]["applied"] is True
    assert "scans" not in trend["data"][0]
    assert client.get(f"{URL}/{check['id']}", headers=plc).json()["scans"] == check["scans"]
    again = client.post(f"{URL}/{check['id']}/apply", json={"why": "twice"}, headers=tech)
    assert again.status_code == 409 and again.json()["field"] == "drift_check"


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda b: {**b, "scans": b["scans"][:3]}, "scans"),
        (lambda b: {**b, "limit_mm": -1.0}, "limit_mm"),
        (lambda b: {**b, "scans": [{**b["scans"][0], "sphere": "x9"}, *b["scans"][1:]]},
         "scans[0].sphere"),
        (lambda b: {**b, "scans": [*b["scans"][:2], {**b["scans"][2], "joints_deg": [1, 2]}]},
         "scans[2].joints_deg[2]"),
        (lambda b: {**b, "scans": [{**b["scans"][0], "profile_mm": [[1, 2, 3]]}, *b["scans"][1:]]},
         "scans[0]"),
        (lambda b: {**b, "extra": 1}, "extra"),
    ],
)  # fmt: skip
def test_bad_checks_are_422_naming_their_field(
    client: TestClient, keys: dict[str, str], paper: int, change: Any, field: str
) -> None:
    body = {"scans": _scans(client, keys["technician"])}
    answer = client.post(URL, json=change(body), headers=auth(keys["technician"]))
    assert answer.status_code == 422, answer.text
    assert answer.json()["field"] == field


def test_missing_things_answer_their_status(
    client: TestClient, keys: dict[str, str], station: str
) -> None:
    tech = auth(keys["technician"])
    nominal = client.get(f"/api/v1/stations/{station}/drift-checks/plan", headers=tech)
    assert nominal.status_code == 409 and nominal.json()["field"] == "station"
    unknown = client.get("/api/v1/stations/nowhere/drift-checks", headers=tech)
    assert unknown.status_code == 404 and unknown.json()["field"] == "station"
    none = client.post(
        f"/api/v1/stations/{station}/drift-checks/5/apply", json={"why": "x"}, headers=tech
    )
    assert none.status_code == 404 and none.json()["field"] == "drift_check"
    plan = client.get(f"/api/v1/stations/{station}/drift-checks/plan?n_scans=3", headers=tech)
    assert plan.status_code == 422 and plan.json()["field"] == "n_scans"
