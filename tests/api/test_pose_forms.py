"""The robot makers' pose forms over REST (both stores): a flexible calibration whose
scans come as KUKA ``xyzabc``, FANUC ``xyzwpr``, ABB ``xyzq`` and 4x4 solves to the true
hand-eye, a product whose flange poses come as FANUC's and ABB's ingests to the true deviations,
every malformed pose is refused with 422 naming its field, and a station YAML whose poses
are FANUC's or ABB's is imported."""

from __future__ import annotations

import re
from typing import Any

import numpy as np
import pytest
import yaml
from fastapi.testclient import TestClient

from backend.engine.frames import (
    as_nested_list,
    transform_from_xyzabc,
    xyzabc_from_transform,
    xyzq_from_transform,
    xyzwpr_from_transform,
)
from tests.api.conftest import auth
from tests.api.test_calibration_sessions import _scans
from tests.api.test_products import DEVIATION, body, post
from tests.services.station_builder import POINTS, Truth, station_document, truth
from tests.station.test_pose_forms import _rewrite

FORMS = ("xyzabc", "xyzwpr", "xyzq", "4x4")


def _as_form(T: np.ndarray, form: str) -> Any:
    if form == "4x4":
        return as_nested_list(T)
    convert = {
        "xyzabc": xyzabc_from_transform,
        "xyzwpr": xyzwpr_from_transform,
        "xyzq": xyzq_from_transform,
    }[form]
    return {form: [float(v) for v in convert(T)]}


def _session(client: TestClient, tech: dict[str, str], station: str) -> str:
    run = client.post(
        f"/api/v1/stations/{station}/calibration-sessions", json={"kind": "flexible"}, headers=tech
    )
    assert run.status_code == 201, run.text
    return f"/api/v1/calibration-sessions/{run.json()['id']}"


def test_scans_in_every_form_solve_the_true_hand_eye(
    client: TestClient, keys: dict[str, str], station: str
) -> None:
    tech = auth(keys["technician"])
    t = truth()
    url = _session(client, tech, station)
    for i, scan in enumerate(_scans(t.T_flange_sensor)):
        T = transform_from_xyzabc(scan["T_base_flange"]["xyzabc"])
        scan = {**scan, "T_base_flange": _as_form(T, FORMS[i % len(FORMS)])}
        added = client.post(f"{url}/sphere-scans", json=scan, headers=tech)
        assert added.status_code == 201, added.text
    review = client.get(url, headers=tech).json()
    kept = [i["body"]["T_base_flange"] for i in review["inputs"]]
    assert [next(iter(p)) if isinstance(p, dict) else "4x4" for p in kept] == [*FORMS, *FORMS]
    solved = client.post(f"{url}/solve", headers=tech)
    assert solved.status_code == 201, solved.text
    (hand_eye,) = solved.json()
    assert np.array(hand_eye["T"]) == pytest.approx(t.T_flange_sensor, abs=1e-6)
    assert hand_eye["residual_rms"] == pytest.approx(0.0, abs=1e-6)


def test_product_flange_poses_of_fanuc_and_abb_give_the_true_deviations(
    client: TestClient, keys: dict[str, str], cell: Truth
) -> None:
    payload = body(cell)
    flexible = [r for r in payload["readings"] if "T_base_flange" in r]
    assert len(flexible) == 2
    for reading, form in zip(flexible, ("xyzwpr", "xyzq"), strict=True):
        reading["T_base_flange"] = _as_form(np.array(reading["T_base_flange"]), form)
    response = post(client, keys["plc"], "SN-FORMS", payload)
    assert response.status_code == 201, response.text
    by_point = {p["point"]: p for p in response.json()["points"]}
    for name, *_ in POINTS:
        expected = np.array(DEVIATION.get(name, (0.0, 0.0, 0.0)))
        assert by_point[name]["deviation_mm"] == pytest.approx(expected, abs=1e-6)


UNIT_Q = [0.5, 0.5, 0.5, 0.5]


@pytest.mark.parametrize(
    ("pose", "field", "message"),
    [
        ({"xyzwpr": [0, 0, 0, 0, 0]}, "T_base_flange.xyzwpr[5]", "Field required"),
        ({"xyzwpr": [0, 0, 0, 0, 0, 0, 0]}, "T_base_flange.xyzwpr", "at most 6"),
        ({"xyzwpr": [0, 0, 0, 0, 0, "0"]}, "T_base_flange.xyzwpr[5]", "valid number"),
        ({"xyzwpr": [0, 0, 0, 0, True, 0]}, "T_base_flange.xyzwpr[4]", "valid number"),
        ({"xyzwpr": [0, 0, 10000.5, 0, 0, 0]}, "T_base_flange.xyzwpr[2]", "less than or equal"),
        ({"xyzwpr": [0, 0, 0, 0, 0, 1e308]}, "T_base_flange.xyzwpr[5]", "less than or equal"),
        ({"xyzq": [0, 0, 0, *UNIT_Q[:3]]}, "T_base_flange.xyzq[6]", "Field required"),
        ({"xyzq": [0, 0, 0, *UNIT_Q, 0]}, "T_base_flange.xyzq", "at most 7"),
        ({"xyzq": [0, 0, 0, 0.5, 0.5, 0.5, None]}, "T_base_flange.xyzq[6]", "valid number"),
        ({"xyzq": [0, 0, 0, 1, 1, 0, 0]}, "T_base_flange.xyzq", r"\|q\| = 1.41421"),
        ({"xyzq": [0, 0, 0, 0, 0, 0, 0]}, "T_base_flange.xyzq", "unit length"),
        ({"xyzq": [0, 0, 0, 0.5, 0.5, 0.5, 0.51]}, "T_base_flange.xyzq", "unit length"),
        ({"xyzq": [-10001, 0, 0, *UNIT_Q]}, "T_base_flange.xyzq[0]", "greater than or equal"),
        ({"xyzabc": [0] * 6, "xyzwpr": [0] * 6}, "T_base_flange", "one form"),
        ({"xyzwpr": [0] * 6, "xyzq": [0, 0, 0, *UNIT_Q]}, "T_base_flange", "one form"),
        ({"xyzq": [0, 0, 0, *UNIT_Q], "xyzabc": [0] * 6}, "T_base_flange", "one form"),
        ({"xyzwpr": [0] * 6, "wpr": 1}, "T_base_flange.wpr", "Extra inputs"),
    ],
)
def test_bad_poses_are_refused_naming_the_field(
    client: TestClient, keys: dict[str, str], station: str, pose: Any, field: str, message: str
) -> None:
    tech = auth(keys["technician"])
    url = _session(client, tech, station)
    scan = {"T_base_flange": pose, "motion": "translation", "centre_mm": [1.0, 2.0, 3.0]}
    response = client.post(f"{url}/sphere-scans", json=scan, headers=tech)
    assert response.status_code == 422, response.text
    assert response.json()["field"] == field
    assert re.search(message, response.json()["error"]), response.json()
    assert client.get(url, headers=tech).json()["inputs"] == []


def test_a_station_in_fanuc_and_abb_forms_is_imported_over_rest(
    client: TestClient, keys: dict[str, str]
) -> None:
    admin = {**auth(keys["admin"]), "Content-Type": "application/yaml"}
    for form in ("xyzwpr", "xyzq"):
        document, count = _rewrite(station_document(f"cell_{form}"), form)
        assert count > 0
        response = client.post("/api/v1/stations", content=yaml.safe_dump(document), headers=admin)
        assert response.status_code == 201, response.text
        stored = client.get(f"/api/v1/stations/cell_{form}", headers=admin).json()
        want = {
            p["name"]: transform_from_xyzabc(p["taught_pose_xyzabc"])
            for p in station_document()["points"]
            if "taught_pose_xyzabc" in p
        }
        got = {
            p["name"]: transform_from_xyzabc(p["robot_pose"])
            for p in stored["points"]
            if p["robot_pose"] is not None
        }
        assert got.keys() == want.keys()
        assert max(float(np.abs(got[k] - want[k]).max()) for k in want) < 1e-12
    bad, _ = _rewrite(station_document("cell_bad"), "xyzq")
    i = next(i for i, p in enumerate(bad["points"]) if "taught_pose_xyzq" in p)
    bad["points"][i]["taught_pose_xyzq"][3] = 2.0
    response = client.post("/api/v1/stations", content=yaml.safe_dump(bad), headers=admin)
    assert response.status_code == 422
    assert response.json()["field"] == f"points[{i}].taught_pose_xyzq"


@pytest.mark.parametrize(
    ("pose", "field"),
    [
        ({"xyzwpr": [900, 200, 800, 10, 170]}, "T_base_flange.xyzwpr[5]"),
        ({"xyzq": [900, 200, 800, 1, 1, 0, 0]}, "T_base_flange.xyzq"),
        ({"xyzq": [900, 200, 800, *UNIT_Q], "xyzabc": [0] * 6}, "T_base_flange"),
    ],
)
def test_target_captures_refuse_bad_pose_forms_naming_the_field(
    client: TestClient, keys: dict[str, str], station: str, pose: Any, field: str
) -> None:
    tech = auth(keys["technician"])
    run = client.post(
        f"/api/v1/stations/{station}/calibration-sessions",
        json={"kind": "stationary"},
        headers=tech,
    )
    url = f"/api/v1/calibration-sessions/{run.json()['id']}"
    capture = {
        "sensor": "S1",
        "T_base_flange": pose,
        "flex": {"hole_centres_px": [[1, 2]]},
        "stationary": {"hole_centres_px": [[1, 2]]},
    }
    response = client.post(f"{url}/target-captures", json=capture, headers=tech)
    assert response.status_code == 422, response.text
    assert response.json()["field"] == field
    assert client.get(url, headers=tech).json()["inputs"] == []
