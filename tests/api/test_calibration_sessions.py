"""Calibration sessions end to end: scans -> hand-eye, captures -> stationary sensor."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.engine.frames import (
    as_nested_list,
    invert,
    rot_x,
    transform_from_rt,
    transform_from_xyzabc,
    transform_points,
)
from backend.sim.cell import SimParams, SimulatedCell
from backend.station.config import PAPER_CELL_PATH, load_station
from tests.api.conftest import auth
from tests.services.station_builder import K, station_document, truth
from tests.services.test_sessions_robot import SEED, certified_distance, exact_scans

SPHERE_BASE = np.array([1000.0, 0.0, 500.0])


def _scans(T_flange_sensor: np.ndarray) -> list[dict[str, Any]]:
    """Exact sphere centres in the sensor frame: 4 translations, then 4 rotations."""
    poses = [
        [1000 + dx, dy, 700 + dz, 0, 180, 0]
        for dx, dy, dz in [(0, 0, 0), (40, 0, 0), (0, 40, 0), (0, 0, 40)]
    ]
    poses += [
        [1000, 0, 700, a, 180 + b, c]
        for a, b, c in [(20, 0, 0), (0, 15, 0), (0, 0, 15), (-25, 10, -10)]
    ]
    scans = []
    for i, pose in enumerate(poses):
        T_base_flange = transform_from_xyzabc(pose)
        centre = transform_points(invert(T_base_flange @ T_flange_sensor), SPHERE_BASE)
        scans.append(
            {
                "T_base_flange": {"xyzabc": pose},
                "motion": "translation" if i < 4 else "rotation",
                "centre_mm": [float(v) for v in centre],
            }
        )
    return scans


def _project(T_cam_face: np.ndarray, holes: np.ndarray) -> list[list[float]]:
    points = np.column_stack([holes[:, :2], np.zeros(len(holes))])
    p = transform_points(T_cam_face, points)
    uv = (np.array(K) @ (p / p[:, 2:3]).T).T
    return [[float(u), float(v)] for u, v, _ in uv]


def test_hand_eye_then_stationary_then_activate(
    client: TestClient, keys: dict[str, str], station: str
) -> None:
    tech = auth(keys["technician"])
    t = truth()
    run = client.post(
        f"/api/v1/stations/{station}/calibration-sessions", json={"kind": "flexible"}, headers=tech
    )
    assert run.status_code == 201, run.text
    run_id = run.json()["id"]
    for scan in _scans(t.T_flange_sensor):
        added = client.post(
            f"/api/v1/calibration-sessions/{run_id}/sphere-scans", json=scan, headers=tech
        )
        assert added.status_code == 201, added.text
    solved = client.post(f"/api/v1/calibration-sessions/{run_id}/solve", headers=tech)
    assert solved.status_code == 201, solved.text
    (hand_eye,) = solved.json()
    assert np.array(hand_eye["T"]) == pytest.approx(t.T_flange_sensor, abs=1e-6)
    assert hand_eye["active"] is False
    assert hand_eye["residual_rms"] == pytest.approx(0.0, abs=1e-6)
    review = client.get(f"/api/v1/calibration-sessions/{run_id}", headers=auth(keys["quality"]))
    assert len(review.json()["inputs"]) == 8
    assert [c["id"] for c in review.json()["calibrations"]] == [hand_eye["id"]]

    run = client.post(
        f"/api/v1/stations/{station}/calibration-sessions",
        json={"kind": "stationary"},
        headers=tech,
    ).json()
    doc = station_document()
    holes_front = np.array(doc["target"]["holes_front_mm"])
    holes_back = np.array(doc["target"]["holes_back_mm"])
    T_front_back = np.array(doc["target"]["T_front_back"], dtype=float)
    T_base_flange = transform_from_xyzabc([900, 200, 800, 10, 170, 5])
    T_flex_front = transform_from_rt(rot_x(175.0), [5.0, -3.0, 210.0])
    T_back_sensor = transform_from_rt(rot_x(182.0), [2.0, 4.0, 250.0])
    T_base_sensor = T_base_flange @ t.T_flange_sensor @ T_flex_front @ T_front_back @ T_back_sensor
    capture = {
        "sensor": "S2",
        "T_base_flange": as_nested_list(T_base_flange),
        "flex": {"hole_centres_px": _project(T_flex_front, holes_front)},
        "stationary": {"hole_centres_px": _project(invert(T_back_sensor), holes_back)},
    }
    url = f"/api/v1/calibration-sessions/{run['id']}"
    assert client.post(f"{url}/target-captures", json=capture, headers=tech).status_code == 201
    before = client.post(f"{url}/solve", headers=tech)
    assert before.status_code == 409  # the hand-eye is not active yet
    assert before.json()["field"] == "flexible"
    activated = client.post(
        f"/api/v1/calibrations/{hand_eye['id']}/activate", json={"why": "new"}, headers=tech
    )
    assert activated.status_code == 200
    solved = client.post(f"{url}/solve", headers=tech)
    assert solved.status_code == 201, solved.text
    (s2,) = solved.json()
    assert np.array(s2["T"]) == pytest.approx(T_base_sensor, abs=1e-5)
    assert s2["inputs"]["hand_eye_calibration_id"] == hand_eye["id"]
    # Each camera sees its face from outside (+z towards it): the session says so.
    assert s2["inputs"]["flex"]["face_toward_camera"] is True
    assert s2["inputs"]["stationary"]["face_toward_camera"] is True

    # A capture that says otherwise is checked against the centres' pose, and refused.
    run = client.post(
        f"/api/v1/stations/{station}/calibration-sessions",
        json={"kind": "stationary"},
        headers=tech,
    ).json()
    url = f"/api/v1/calibration-sessions/{run['id']}"
    capture["stationary"] = {**capture["stationary"], "face_toward_camera": False}
    assert client.post(f"{url}/target-captures", json=capture, headers=tech).status_code == 201
    refused = client.post(f"{url}/solve", headers=tech)
    assert refused.status_code == 422
    assert refused.json()["field"] == "captures[0].stationary.face_toward_camera"
    assert "away from it" in refused.json()["error"]


def test_session_refusals(client: TestClient, keys: dict[str, str], station: str) -> None:
    tech = auth(keys["technician"])
    base = f"/api/v1/stations/{station}/calibration-sessions"
    response = client.post(base, json={"kind": "both"}, headers=tech)
    assert (response.status_code, response.json()["field"]) == (422, "kind")
    for role in ("quality", "plc"):
        assert (
            client.post(base, json={"kind": "flexible"}, headers=auth(keys[role])).status_code
            == 403
        )
    assert client.post(base, json={"kind": "flexible"}).status_code == 401
    run = client.post(base, json={"kind": "flexible"}, headers=tech).json()
    url = f"/api/v1/calibration-sessions/{run['id']}"
    assert client.post(f"{url}/solve", headers=tech).status_code == 409
    scan = {"T_base_flange": {"xyzabc": [0, 0, 0, 0, 0, 0]}, "motion": "translation"}
    response = client.post(f"{url}/sphere-scans", json=scan, headers=tech)
    assert response.status_code == 422
    assert "exactly one" in response.json()["error"]
    response = client.post(
        f"{url}/sphere-scans", json={**scan, "centre_mm": [1, 2, 3], "motion": "spin"}, headers=tech
    )
    assert (response.status_code, response.json()["field"]) == (422, "motion")
    capture = {
        "sensor": "S1",
        "T_base_flange": {"xyzabc": [0] * 6},
        "flex": {"hole_centres_px": [[1, 2]]},
        "stationary": {"hole_centres_px": [[1, 2]]},
    }
    response = client.post(f"{url}/target-captures", json=capture, headers=tech)
    assert response.status_code == 409  # a flexible session takes sphere scans
    for side in ("yes", 1, 0):
        bad = {**capture, "flex": {**capture["flex"], "face_toward_camera": side}}
        response = client.post(f"{url}/target-captures", json=bad, headers=tech)
        assert (response.status_code, response.json()["field"]) == (
            422,
            "flex.face_toward_camera",
        )
    for _ in range(3):  # three identical scans: the engine refuses, naming the scan
        client.post(f"{url}/sphere-scans", json={**scan, "centre_mm": [1, 2, 3]}, headers=tech)
    response = client.post(f"{url}/solve", headers=tech)
    assert response.status_code == 422
    assert response.json()["field"]
    assert client.get("/api/v1/calibration-sessions/999", headers=tech).status_code == 404


# --- robot sessions (issue 9) ---------------------------------------------------------


@pytest.fixture
def paper(client: TestClient, keys: dict[str, str]) -> str:
    """The paper's cell imported through the API; its name."""
    response = client.post(
        "/api/v1/stations",
        content=PAPER_CELL_PATH.read_text(encoding="utf-8"),
        headers={**auth(keys["admin"]), "Content-Type": "application/yaml"},
    )
    assert response.status_code == 201, response.text
    return str(response.json()["name"])


def _robot_session(client: TestClient, station: str, key: str) -> str:
    run = client.post(
        f"/api/v1/stations/{station}/calibration-sessions",
        json={"kind": "robot"},
        headers=auth(key),
    )
    assert run.status_code == 201, run.text
    assert run.json()["kind"] == "robot"
    return f"/api/v1/calibration-sessions/{run.json()['id']}"


def test_robot_scan_plan(client: TestClient, keys: dict[str, str], paper: str) -> None:
    tech = auth(keys["technician"])
    url = _robot_session(client, paper, keys["technician"])
    planned = client.post(f"{url}/robot-plan", json={"n_scans": 24, "seed": 2}, headers=tech)
    assert planned.status_code == 201, planned.text
    body = planned.json()
    plan = body["plan"]
    assert body["n_scans"] == 24 and body["hand_eye_calibration_id"] is None
    # No hand-eye in force: the plan starts from the flexible sensor's design pose.
    design = load_station().flexible_sensor.design_pose()
    assert np.array(body["T_flange_sensor0"]) == pytest.approx(design, abs=1e-9)
    assert np.array(plan["joints_deg"]).shape == (24, 6)
    assert set(plan["spheres"]) == {"sphere1", "sphere2"} and len(plan["spheres"]) == 24
    assert np.array(plan["T_base_flange"]).shape == (24, 4, 4)
    assert 1.0 < plan["condition_number"] < 1e4
    assert 0.0 < plan["expected_flange_error_mm"] < 0.5
    # The plan is kept with the session, for review.
    review = client.get(url, headers=auth(keys["quality"])).json()
    assert [i["kind"] for i in review["inputs"]] == ["robot_plan"]
    assert review["inputs"][0]["id"] == body["input_id"]


def test_robot_calibration_solve_activate_difference_rollback(
    client: TestClient, keys: dict[str, str], paper: str
) -> None:
    tech, quality = auth(keys["technician"]), auth(keys["quality"])
    url = _robot_session(client, paper, keys["technician"])
    scans = exact_scans()
    # One scan as the cell takes it: the raw stripe, fitted by the station.
    cell = SimulatedCell(load_station(), SEED, SimParams())
    cell.move_joints(np.asarray(scans[0]["joints_deg"]))
    stripe = cell.capture_profile("flex")
    raw = {
        "sphere": scans[0]["sphere"],
        "joints_deg": scans[0]["joints_deg"],
        "T_base_flange": as_nested_list(cell.reported_flange_pose()),
        "profile_mm": [None if np.isnan(p[0]) else [float(v) for v in p] for p in stripe],
    }
    added = client.post(f"{url}/robot-scans", json=raw, headers=tech)
    assert added.status_code == 201, added.text
    fitted = np.array(added.json()["body"]["fit"]["centre_mm"])
    assert np.linalg.norm(fitted - scans[0]["centre_mm"]) < 0.2  # joint and stripe noise
    for scan in scans[1:]:
        added = client.post(f"{url}/robot-scans", json=scan, headers=tech)
        assert added.status_code == 201, added.text

    for body, field in [
        (None, "certified_distance_mm"),
        ({}, "certified_distance_mm"),
        ({"certified_distance_mm": -1700.0}, "certified_distance_mm"),
        ({"certified_distance_mm": 0}, "certified_distance_mm"),
        ({"certified_distance_mm": "far"}, "certified_distance_mm"),
        ({"distance": 1700.0}, "distance"),
    ]:
        response = client.post(f"{url}/solve", json=body, headers=tech)
        assert (response.status_code, response.json()["field"]) == (422, field), body
    response = client.post(
        f"{url}/solve",
        content=b'{"certified_distance_mm": NaN}',
        headers={**tech, "Content-Type": "application/json"},
    )
    assert (response.status_code, response.json()["field"]) == (422, "certified_distance_mm")
    for role in ("quality", "plc"):
        response = client.post(
            f"{url}/solve", json={"certified_distance_mm": 1700.0}, headers=auth(keys[role])
        )
        assert response.status_code == 403
    assert client.post(f"{url}/solve", json={"certified_distance_mm": 1700.0}).status_code == 401

    solved = client.post(
        f"{url}/solve", json={"certified_distance_mm": certified_distance()}, headers=tech
    )
    assert solved.status_code == 201, solved.text
    (first,) = solved.json()
    assert (first["kind"], first["pose"], first["active"]) == ("robot", "T_flange_sensor", False)
    result = first["result"]
    assert len(first["residuals"]) == len(scans) == len(result["residuals_mm"])
    assert first["residual_rms"] < 0.05  # one scan carries the cell's noise
    assert result["kept"] and result["dropped"]  # the base frame's placement is not seen
    assert len(result["kept"]) + len(result["dropped"]) == len(result["singular_values"])
    assert np.array(result["robot"]["T_flange_sensor"]) == pytest.approx(np.array(first["T"]))
    assert first["inputs"]["certified_distance_mm"] == pytest.approx(certified_distance())
    assert len(first["inputs"]["scans"]) == len(scans)
    sensor = f"/api/v1/stations/{paper}/sensors/flex"
    for role in ("quality", "plc"):
        response = client.post(
            f"/api/v1/calibrations/{first['id']}/activate",
            json={"why": "x"},
            headers=auth(keys[role]),
        )
        assert response.status_code == 403
    activated = client.post(
        f"/api/v1/calibrations/{first['id']}/activate", json={"why": "robot"}, headers=tech
    )
    assert activated.status_code == 200, activated.text
    assert client.get(f"/api/v1/calibrations/{first['id']}", headers=quality).json()["active"]

    # A second solve, with a certified distance 0.5 mm longer: another robot calibration.
    again = client.post(
        f"{url}/solve", json={"certified_distance_mm": certified_distance() + 0.5}, headers=tech
    )
    (second,) = again.json()
    diff = client.get(
        "/api/v1/calibrations/diff", params={"a": first["id"], "b": second["id"]}, headers=quality
    )
    assert diff.status_code == 200, diff.text
    d = diff.json()
    assert d["pose"] == "T_flange_sensor"
    assert d["flange"]["poses"] == len(scans)
    assert 0.0 < d["flange"]["median_mm"] <= d["flange"]["max_mm"] < 2.0
    assert (
        client.post(
            f"/api/v1/calibrations/{second['id']}/activate", json={"why": "longer"}, headers=tech
        ).json()["previous_id"]
        == first["id"]
    )
    history = client.get(f"{sensor}/calibrations", headers=quality).json()
    assert [c["kind"] for c in history["calibrations"]] == ["robot", "robot"]
    assert history["active_id"] == second["id"]
    back = client.post(f"{sensor}/rollback", json={"why": "undo"}, headers=tech)
    assert back.status_code == 200 and back.json()["activated_id"] == first["id"]
    review = client.get(url, headers=quality).json()
    assert [c["id"] for c in review["calibrations"]] == [first["id"], second["id"]]
    assert client.get(url, headers=auth(keys["plc"])).status_code == 403


def test_robot_session_refusals(client: TestClient, keys: dict[str, str], paper: str) -> None:
    tech = auth(keys["technician"])
    url = _robot_session(client, paper, keys["technician"])
    scan = exact_scans()[0]
    cases: list[tuple[dict[str, Any], str]] = [
        ({**scan, "joints_deg": scan["joints_deg"][:5]}, "joints_deg[5]"),  # the missing one
        ({**scan, "joints_deg": [*scan["joints_deg"], 0.0]}, "joints_deg"),
        ({**scan, "joints_deg": [0, 0, 500, 0, 0, 0]}, "joints_deg[2]"),
        ({**scan, "sphere": "sphere9"}, "sphere"),
        ({k: v for k, v in scan.items() if k != "sphere"}, "sphere"),
        ({k: v for k, v in scan.items() if k != "joints_deg"}, "joints_deg"),
        ({**scan, "profile_mm": [[0, 0, 250]] * 3}, ""),  # both sources
        ({**scan, "centre_mm": None, "profile_mm": [[0.0, 0.0, 250.0]] * 3}, "profile_mm"),
    ]
    for body, field in cases:
        response = client.post(f"{url}/robot-scans", json=body, headers=tech)
        assert (response.status_code, response.json()["field"]) == (422, field), body
    response = client.post(
        f"{url}/robot-scans",
        content=json.dumps({**scan, "joints_deg": [0, 0, "NaN"]}).replace('"NaN"', "NaN"),
        headers={**tech, "Content-Type": "application/json"},
    )
    assert (response.status_code, response.json()["field"]) == (422, "joints_deg[2]")
    for body, field in [({"n_scans": 5}, "n_scans"), ({"seed": -1}, "seed")]:
        response = client.post(f"{url}/robot-plan", json=body, headers=tech)
        assert (response.status_code, response.json()["field"]) == (422, field)
    for role in ("quality", "plc"):
        for path, body in [("robot-plan", {}), ("robot-scans", scan)]:
            response = client.post(f"{url}/{path}", json=body, headers=auth(keys[role]))
            assert response.status_code == 403
    assert client.post(f"{url}/robot-scans", json=scan).status_code == 401
    assert client.post(f"{url}/robot-plan", json={}).status_code == 401
    # Solving with nothing to solve, then with too few scans (the engine names the field).
    response = client.post(f"{url}/solve", json={"certified_distance_mm": 1700.0}, headers=tech)
    assert (response.status_code, response.json()["field"]) == (409, "scans")
    for s in exact_scans()[:5]:
        assert client.post(f"{url}/robot-scans", json=s, headers=tech).status_code == 201
    response = client.post(f"{url}/solve", json={"certified_distance_mm": 1700.0}, headers=tech)
    assert (response.status_code, response.json()["field"]) == (422, "scans")
    assert "at least" in response.json()["error"]
    # Robot inputs go to robot sessions only; a plain session takes no certified distance.
    flexible = client.post(
        f"/api/v1/stations/{paper}/calibration-sessions", json={"kind": "flexible"}, headers=tech
    ).json()
    other = f"/api/v1/calibration-sessions/{flexible['id']}"
    response = client.post(f"{other}/robot-scans", json=scan, headers=tech)
    assert (response.status_code, response.json()["field"]) == (409, "kind")
    response = client.post(f"{other}/robot-plan", json={}, headers=tech)
    assert (response.status_code, response.json()["field"]) == (409, "kind")
    response = client.post(f"{other}/solve", json={"certified_distance_mm": 1.0}, headers=tech)
    assert (response.status_code, response.json()["field"]) == (422, "certified_distance_mm")
    response = client.post(f"{url}/robot-plan", json={"calibration_id": 2**31 - 1}, headers=tech)
    assert (response.status_code, response.json()["field"]) == (422, "calibration_id")
    missing = "/api/v1/calibration-sessions/999999/robot-scans"
    assert client.post(missing, json=scan, headers=tech).status_code == 404
