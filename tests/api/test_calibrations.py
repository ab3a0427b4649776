"""Calibration routes: review, activate (technician/admin), history, rollback, difference."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from backend.engine.frames import rot_x, transform_from_rt
from backend.services import calibrations
from backend.services.stations import get_sensor, get_station
from db.session import transaction
from tests.api.conftest import auth, factory_of
from tests.services.station_builder import Truth

BASE = "/api/v1/stations/test_cell/sensors/S2"


def _new_s2(client: TestClient, cell: Truth) -> tuple[int, int]:
    """A second calibration of S2, 0.5 mm and 1 deg off the truth; (old id, new id)."""
    T = cell.T_base_sensor["S2"] @ transform_from_rt(rot_x(1.0), [0.3, 0.4, 0.0])
    with transaction(factory_of(client)) as session:
        sensor = get_sensor(session, get_station(session, "test_cell").id, "S2")
        old = calibrations.active_calibration_id(session, sensor.id)
        new = calibrations.record_calibration(
            session,
            sensor,
            T.tolist(),
            inputs={},
            result={},
            residuals=[],
            residual_rms=None,
            warnings=["made up"],
            who="t",
        ).id
    assert old is not None
    return old, new


def test_activate_history_rollback_diff(
    client: TestClient, keys: dict[str, str], cell: Truth
) -> None:
    old, new = _new_s2(client, cell)
    tech = auth(keys["technician"])
    review = client.get(f"/api/v1/calibrations/{new}", headers=auth(keys["quality"]))
    assert review.status_code == 200
    assert review.json()["active"] is False
    assert review.json()["warnings"] == ["made up"]
    assert review.json()["pose"] == "T_base_sensor"
    response = client.post(
        f"/api/v1/calibrations/{new}/activate", json={"why": "moved"}, headers=tech
    )
    assert response.status_code == 200, response.text
    event = response.json()
    assert (event["activated_id"], event["previous_id"], event["why"]) == (new, old, "moved")
    assert event["who"].startswith("technician-")
    again = client.post(f"/api/v1/calibrations/{new}/activate", json={"why": "x"}, headers=tech)
    assert again.status_code == 409
    diff = client.get(f"/api/v1/calibrations/diff?a={old}&b={new}", headers=tech).json()
    assert diff["translation_norm_mm"] == pytest.approx(0.5)
    assert diff["rotation_deg"] == pytest.approx(1.0)
    history = client.get(f"{BASE}/calibrations", headers=tech).json()
    assert history["active_id"] == new
    assert [c["id"] for c in history["calibrations"]] == [old, new]
    assert [e["action"] for e in history["events"]] == ["activate", "activate"]
    back = client.post(f"{BASE}/rollback", json={"why": "bad"}, headers=auth(keys["admin"]))
    assert back.status_code == 200
    assert back.json()["activated_id"] == old
    history = client.get(f"{BASE}/calibrations", headers=tech).json()
    assert history["active_id"] == old
    assert history["events"][-1]["action"] == "rollback"
    none_left = client.post(f"{BASE}/rollback", json={"why": "more"}, headers=tech)
    assert none_left.status_code == 409


@pytest.mark.parametrize("role", ["quality", "plc"])
def test_only_technicians_and_admins_change_calibrations(
    client: TestClient, keys: dict[str, str], cell: Truth, role: str
) -> None:
    _, new = _new_s2(client, cell)
    headers = auth(keys[role])
    assert (
        client.post(
            f"/api/v1/calibrations/{new}/activate", json={"why": "x"}, headers=headers
        ).status_code
        == 403
    )
    assert client.post(f"{BASE}/rollback", json={"why": "x"}, headers=headers).status_code == 403
    assert client.post(f"{BASE}/rollback", json={"why": "x"}).status_code == 401


def test_plc_reads_no_calibrations(client: TestClient, keys: dict[str, str], cell: Truth) -> None:
    assert client.get(f"{BASE}/calibrations", headers=auth(keys["plc"])).status_code == 403


def test_bad_calibration_requests(client: TestClient, keys: dict[str, str], cell: Truth) -> None:
    tech = auth(keys["technician"])
    assert client.get("/api/v1/calibrations/999999", headers=tech).status_code == 404
    response = client.get("/api/v1/calibrations/0", headers=tech)
    assert response.status_code == 422
    assert response.json()["field"] == "calibration_id"
    response = client.post("/api/v1/calibrations/1/activate", json={}, headers=tech)
    assert response.status_code == 422
    assert response.json()["field"] == "why"
    response = client.post("/api/v1/calibrations/1/activate", json={"why": " "}, headers=tech)
    assert response.status_code in {409, 422}
    assert (
        client.get(
            "/api/v1/stations/test_cell/sensors/ghost/calibrations", headers=tech
        ).status_code
        == 404
    )
    s1 = client.get("/api/v1/stations/test_cell/sensors/S1/calibrations", headers=tech).json()[
        "active_id"
    ]
    flex = client.get("/api/v1/stations/test_cell/sensors/flex/calibrations", headers=tech).json()[
        "active_id"
    ]
    response = client.get(f"/api/v1/calibrations/diff?a={s1}&b={flex}", headers=tech)
    assert response.status_code == 422
    assert response.json()["field"] == "b"
