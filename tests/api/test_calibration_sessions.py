"""Calibration sessions end to end: scans -> hand-eye, captures -> stationary sensor."""

from __future__ import annotations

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
from tests.api.conftest import auth
from tests.services.station_builder import K, station_document, truth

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
    for _ in range(3):  # three identical scans: the engine refuses, naming the scan
        client.post(f"{url}/sphere-scans", json={**scan, "centre_mm": [1, 2, 3]}, headers=tech)
    response = client.post(f"{url}/solve", headers=tech)
    assert response.status_code == 422
    assert response.json()["field"]
    assert client.get("/api/v1/calibration-sessions/999", headers=tech).status_code == 404
