"""Robot-layer routes: list and read (readers), activate, rollback and back to nominal
(technicians), each audited; back to nominal only with the predicted loss confirmed."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from backend.services import robot_models
from backend.services.stations import get_station
from db.session import transaction
from tests.api.conftest import auth, factory_of
from tests.services.station_builder import Truth, station_yaml
from tests.utils.synthetic import shifted_robot

BASE = "/api/v1/stations/test_cell/robot-models"


def _models(client: TestClient, *shifts: float) -> list[int]:
    """Robot models of the test cell (as drift updates: no robot scans), not in force."""
    with transaction(factory_of(client)) as session:
        station_id = get_station(session, "test_cell").id
        return [
            robot_models.record_robot_model(
                session, station_id, shifted_robot(s), source="drift", who="t", note=f"{s} mm"
            ).id
            for s in shifts
        ]


def test_the_robot_layer_over_rest(client: TestClient, keys: dict[str, str], cell: Truth) -> None:
    tech, quality = auth(keys["technician"]), auth(keys["quality"])
    empty = client.get(BASE, headers=quality).json()
    assert (empty["in_force_id"], empty["count"], empty["data"], empty["events"]) == (
        None, 0, [], [],
    )  # fmt: skip
    assert empty["warnings"] == []
    nothing = client.get(f"{BASE}/nominal-preview", headers=quality)
    assert nothing.status_code == 409 and nothing.json()["field"] == "station"
    a, b = _models(client, 0.4, 0.7)
    event = client.post(f"{BASE}/{a}/activate", json={"why": "commissioning"}, headers=tech)
    assert event.status_code == 200, event.text
    assert (event.json()["action"], event.json()["activated_id"]) == ("activate", a)
    assert event.json()["who"].startswith("technician-")
    again = client.post(f"{BASE}/{a}/activate", json={"why": "again"}, headers=tech)
    assert again.status_code == 409 and again.json()["field"] == "robot_model_id"
    client.post(f"{BASE}/{b}/activate", json={"why": "drift update"}, headers=tech)
    listed = client.get(BASE, headers=quality).json()
    assert listed["in_force_id"] == b and listed["count"] == 2
    assert [(m["id"], m["in_force"], m["source"]) for m in listed["data"]] == [
        (a, False, "drift"), (b, True, "drift"),
    ]  # fmt: skip
    # The hand-eye in force (the truth's, recorded plainly) went through the nominal robot.
    (warning,) = listed["warnings"]
    assert "the nominal robot" in warning and f"robot model {b} is in force" in warning
    one = client.get(f"{BASE}/{b}", headers=quality).json()
    assert one["note"] == "0.7 mm" and one["model"]["kept"] == ["base x"]
    preview = client.get(f"{BASE}/nominal-preview", headers=quality).json()
    assert preview["robot_model_id"] == b and preview["poses_from"] == "random work poses"
    assert preview["flange_difference_mm"]["median"] == pytest.approx(0.7, abs=1e-9)
    wrong = client.post(f"{BASE}/nominal", json={"why": "x", "confirm_loss_mm": 0.4}, headers=tech)
    assert wrong.status_code == 422 and wrong.json()["field"] == "confirm_loss_mm"
    assert "0.700 mm" in wrong.json()["error"]
    done = client.post(f"{BASE}/nominal", json={"why": "robot replaced", "confirm_loss_mm": 0.7},
                       headers=tech)  # fmt: skip
    assert done.status_code == 200
    assert (done.json()["action"], done.json()["activated_id"], done.json()["previous_id"]) == (
        "nominal", None, b,
    )  # fmt: skip
    back = client.post(f"{BASE}/rollback", json={"why": "mistake"}, headers=auth(keys["admin"]))
    assert back.status_code == 200 and back.json()["activated_id"] == b
    back = client.post(f"{BASE}/rollback", json={"why": "older"}, headers=tech)
    assert back.status_code == 200 and back.json()["activated_id"] == a
    last = client.post(f"{BASE}/rollback", json={"why": "more"}, headers=tech)
    assert last.status_code == 409 and last.json()["field"] == "station"
    actions = [e["action"] for e in client.get(BASE, headers=quality).json()["events"]]
    assert actions == ["activate", "activate", "nominal", "rollback", "rollback"]


@pytest.mark.parametrize(
    ("method", "path", "body", "status", "field"),
    [
        ("GET", "/api/v1/stations/ghost/robot-models", None, 404, "station"),
        ("GET", f"{BASE}/999999", None, 404, "robot_model_id"),
        ("GET", f"{BASE}/0", None, 422, "robot_model_id"),
        ("POST", f"{BASE}/999999/activate", {"why": "x"}, 404, "robot_model_id"),
        ("POST", f"{BASE}/1/activate", {}, 422, "why"),
        ("POST", f"{BASE}/1/activate", {"why": " "}, 422, "why"),
        ("POST", f"{BASE}/rollback", {"why": "x"}, 409, "station"),
        ("POST", f"{BASE}/nominal", {"why": "x"}, 422, "confirm_loss_mm"),
        ("POST", f"{BASE}/nominal", {"why": "x", "confirm_loss_mm": "a"}, 422, "confirm_loss_mm"),
        ("POST", f"{BASE}/nominal", {"why": "x", "confirm_loss_mm": 1.0}, 409, "station"),
    ],
)
def test_bad_robot_layer_requests(
    client: TestClient,
    keys: dict[str, str],
    cell: Truth,
    method: str,
    path: str,
    body: dict[str, object] | None,
    status: int,
    field: str,
) -> None:
    _models(client, 0.5)
    response = client.request(method, path, json=body, headers=auth(keys["technician"]))
    assert response.status_code == status, response.text
    assert response.json()["field"] == field


def test_a_robot_model_of_another_station_is_not_found(
    client: TestClient, keys: dict[str, str], cell: Truth
) -> None:
    (model,) = _models(client, 0.5)
    other = client.post(
        "/api/v1/stations",
        content=station_yaml("other"),
        headers={**auth(keys["admin"]), "Content-Type": "application/yaml"},
    )
    assert other.status_code == 201
    response = client.post(
        f"/api/v1/stations/other/robot-models/{model}/activate",
        json={"why": "x"},
        headers=auth(keys["technician"]),
    )
    assert response.status_code == 404 and response.json()["field"] == "robot_model_id"
