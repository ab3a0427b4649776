"""The master-check routes: a technician records the master's reference, the PLC bridge
posts a check's loads, the check names each stationary sensor's motion, a technician (or
the station's ``master_check.auto_apply``) puts the update in force; a knock is refused
with an alarm; bad input is a 4xx naming its field.

The store holds the paper cell with every sensor's true pose in force and the nominal
robot; the master is the noise-free simulated cell's part (``SimParams.noise_free``: the
reported flange pose is the true one), re-seated on every load."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.services import calibrations
from backend.services.stations import get_sensor, import_station, spec_from_config
from backend.sim.cell import SimParams, SimulatedCell
from backend.station.config import load_station
from db.models import ActivationEvent, Calibration
from db.session import transaction
from tests.api.conftest import auth, factory_of

STATION = load_station()
URL = f"/api/v1/stations/{STATION.name}/master-checks"


@pytest.fixture
def sim(client: TestClient, keys: dict[str, str]) -> SimulatedCell:
    """The paper cell in the store, every sensor's true pose in force; its simulated cell."""
    cell = SimulatedCell(STATION, 4, SimParams.noise_free())
    with transaction(factory_of(client)) as session:
        station_id = import_station(session, spec_from_config(STATION)).id
        poses = {STATION.flexible_sensor.name: cell.truth.T_flange_flex, **cell.truth.T_base_sensor}
        for name, T in poses.items():
            made = calibrations.record_calibration(
                session, get_sensor(session, station_id, name), T.tolist(), inputs={},
                result={}, residuals=[], residual_rms=None, warnings=[], who="t",
            )  # fmt: skip
            calibrations.activate(session, made.id, "t", "ground truth")
    return cell


def _loads(cell: SimulatedCell, first: int, n: int) -> list[dict[str, Any]]:
    return [
        {"readings": cell.remeasure_product("MASTER", 0, first + k).as_json()["readings"]}
        for k in range(n)
    ]


def _base_shift(cell: SimulatedCell, sensor: str, t_sensor: list[float]) -> np.ndarray:
    """Knock ``sensor`` by ``t_sensor`` (its own frame); the move in the base frame."""
    before = cell.truth.T_base_sensor[sensor][:3, 3].copy()
    cell.knock_sensor(sensor, np.asarray(t_sensor), np.zeros(3))
    return cell.truth.T_base_sensor[sensor][:3, 3] - before


def test_the_reference_a_check_its_update_and_a_knock_refused(
    client: TestClient, keys: dict[str, str], sim: SimulatedCell
) -> None:
    plc, tech = auth(keys["plc"]), auth(keys["technician"])
    assert client.post(URL, json={"loads": _loads(sim, 0, 1)}, headers=plc).status_code == 409
    assert client.get(f"{URL}/reference", headers=plc).status_code == 404
    made = client.post(f"{URL}/reference", json={"loads": _loads(sim, 0, 3), "why": "day 0"},
                       headers=tech)  # fmt: skip
    assert made.status_code == 201, made.text
    reference = made.json()
    assert reference["loads"] == 3 and reference["serial"] == "MASTER"
    assert set(reference["points"]) == {p.name for p in STATION.points}
    assert client.get(f"{URL}/reference", headers=plc).json()["id"] == reference["id"]

    # S07 warms 0.08 mm away along its own axes, S05 is knocked 0.5 mm
    moved = _base_shift(sim, "S07", [0.05, -0.04, 0.05])
    _base_shift(sim, "S05", [0.3, 0.4, 0.0])
    answer = client.post(URL, json={"loads": _loads(sim, 3, 2)}, headers=plc)
    assert answer.status_code == 201, answer.text
    check = answer.json()
    by = {s["sensor"]: s for s in check["sensors"]}
    # the cell's calibration does not know the motion: its points read -moved in base
    np.testing.assert_allclose(by["S07"]["translation_mm"], -moved, atol=1e-6)
    assert by["S07"]["fixed"] == ["tx", "ty", "tz"] and by["S07"]["dropped"] == ["rx", "ry", "rz"]
    assert by["S07"]["verdict"] == "out" and by["S07"]["plausible"]
    assert by["S05"]["shift_mm"] == pytest.approx(0.5, abs=1e-6) and not by["S05"]["plausible"]
    assert all(by[s]["shift_mm"] < 1e-6 for s in by if s not in ("S05", "S07"))
    assert check["verdict"] == "out" and not check["plausible"]
    assert "S05 moved 0.500 mm" in check["alarm"] and not check["applied"]
    assert sorted(check["proposed"]) == ["S07"]
    assert check["flexible_residual_rms_mm"] < 1e-6

    trend = client.get(URL, headers=plc).json()
    assert trend["count"] == 1 and "result" not in trend["data"][0]
    assert (
        client.post(f"{URL}/{check['id']}/apply", json={"why": "x"}, headers=plc).status_code == 403
    )
    applied = client.post(f"{URL}/{check['id']}/apply", json={"why": "S07 warm"}, headers=tech)
    assert applied.status_code == 200, applied.text
    new_id = applied.json()["applied_calibration_ids"]["S07"]
    with factory_of(client)() as session:
        row = session.get(Calibration, new_id)
        assert row is not None and row.kind == "stationary"
        assert row.inputs["master_check_id"] == check["id"]
        # the new calibration is the sensor's true new pose
        np.testing.assert_allclose(np.asarray(row.T), sim.truth.T_base_sensor["S07"], atol=1e-6)
        event = session.query(ActivationEvent).order_by(ActivationEvent.id.desc()).first()
        assert event is not None and event.activated_id == new_id and event.why == "S07 warm"
    again = client.post(f"{URL}/{check['id']}/apply", json={"why": "again"}, headers=tech)
    assert again.status_code == 409 and again.json()["field"] == "master_check"

    second = client.post(URL, json={"loads": _loads(sim, 5, 1)}, headers=plc).json()
    by = {s["sensor"]: s for s in second["sensors"]}
    assert by["S07"]["shift_mm"] < 1e-6 and by["S07"]["verdict"] == "ok"
    assert not by["S05"]["plausible"] and second["proposed"] == {}
    refused = client.post(f"{URL}/{second['id']}/apply", json={"why": "x"}, headers=tech)
    assert refused.status_code == 409 and "S05 moved" in refused.json()["error"]
    whole = client.get(f"{URL}/{second['id']}", headers=plc).json()
    assert len(whole["result"]["seatings"]) == 1
    assert client.get(f"{URL}/999", headers=plc).status_code == 404


def test_bad_loads_name_their_field(
    client: TestClient, keys: dict[str, str], sim: SimulatedCell
) -> None:
    tech = auth(keys["technician"])
    loads = _loads(sim, 0, 1)
    short = [{"readings": loads[0]["readings"][:-1]}]
    answer = client.post(f"{URL}/reference", json={"loads": short, "why": "x"}, headers=tech)
    assert answer.status_code == 422 and answer.json()["field"] == "loads[0].readings"
    stray = [{"readings": [{**r, "T_base_flange": None} for r in loads[0]["readings"]]}]
    answer = client.post(f"{URL}/reference", json={"loads": stray, "why": "x"}, headers=tech)
    assert answer.status_code == 422
    assert answer.json()["field"] == "loads[0].readings[0].T_base_flange"
    answer = client.post(f"{URL}/reference", json={"loads": [], "why": "x"}, headers=tech)
    assert answer.status_code == 422 and answer.json()["field"] == "loads"
