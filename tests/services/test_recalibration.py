"""The robot model survives the wizard's main path (issue 15).

The simulated cell (seed 0) is commissioned as ``hvi run`` does: the hand-eye, the robot
calibration (its robot model put in force with it), the stationary sensors. Then the
technician's routine recalibration, as the wizard's main path makes it: a plain
``flexible`` session of the sphere's ten taught scans, solved and activated, then a
``stationary`` session of every sensor's target capture, solved and activated. The same
products (same serials and seeds, so the same parts and readings, cycle 2) are judged
before and after, and graded against the simulated CMM.

Through the robot layer the recalibration leaves the robot model in force and the
products as good as before; the old path (the hand-eye and the stationary sensors solved
through the nominal robot, as before the robot layer) is shown for contrast.
"""

from __future__ import annotations

import shutil
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sqlalchemy.orm import Session

from backend.engine.frames import as_nested_list
from backend.services import calibrations, demo, inspection, robot_models, sessions
from backend.services.cell import profile_json
from backend.services.stations import get_station, sensors_of
from backend.sim.cell import SimulatedCell
from backend.sim.driver import SimDriver
from backend.station.captures import capture_sphere_scans, capture_stationary, find_target_holes
from backend.station.config import load_station
from backend.station.driver import StationDriver
from db.migrate import upgrade
from db.session import make_engine, make_sessionmaker, transaction

PRODUCTS = 4
WHO, WHY = "technician", "flexible sensor replaced"


@pytest.fixture(scope="module")
def commissioned(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("recalibration")
    url = f"sqlite:///{directory / 'hvi.db'}"
    upgrade(url)
    engine = make_engine(url)
    with transaction(make_sessionmaker(engine)) as session:
        demo.prepare(session, demo.keys_path(url), SimDriver, progress=[].append)
    engine.dispose()
    return directory / "hvi.db"


@pytest.fixture
def session(commissioned: Path, tmp_path: Path) -> Any:
    shutil.copy2(commissioned, tmp_path / "hvi.db")
    engine = make_engine(f"sqlite:///{tmp_path / 'hvi.db'}")
    with make_sessionmaker(engine)() as s:
        yield s
    engine.dispose()


def _judge(session: Session, cycle: int) -> dict[str, Any]:
    """The line's first products judged (cycle ``cycle``), against the simulated CMM."""
    config = load_station()
    cell = SimulatedCell(config, demo.LINE_SEED)
    flexible = {p.name for p in config.points if p.sensor == config.flexible_sensor.name}
    work, cmm, nok, answers = [], [], 0, []
    for i in range(PRODUCTS):
        serial = f"SIM000-{i:06d}"
        reading = cell.measure_product(serial, seed=i)
        answer = inspection.ingest_product(
            session, config.name, serial, cycle, datetime(2026, 12, 1, tzinfo=UTC),
            [
                inspection.Reading(
                    r.point, tuple(float(v) for v in r.p_sensor_mm),
                    None if r.T_base_flange is None else as_nested_list(r.T_base_flange),
                    r.sensor, None if r.joints_deg is None else tuple(r.joints_deg),
                )
                for r in reading.readings
            ],
            {},
        ).body  # fmt: skip
        truth = cell.cmm_measure(serial, seed=i)
        for p in answer["points"]:
            if p["point"] in flexible:
                work.append(p["work_mm"])
                cmm.append(truth[p["point"]])
                nok += not p["ok"]
        answers.append(answer)
    work_a, cmm_a = np.asarray(work), np.asarray(cmm)
    return {
        "work": work_a,
        "mean_abs_vs_cmm_mm": float(np.mean(np.abs(work_a - cmm_a))),
        "flexible_nok": nok,
        "robot_model_id": {a["robot_model_id"] for a in answers},
    }


def _recalibrate(session: Session, driver: StationDriver) -> None:
    """The wizard's main path through the services: hand-eye from the taught sphere
    scans, activated; every stationary sensor from its target capture, activated."""
    config = driver.station
    run = sessions.create_session(session, config.name, "flexible", {}, WHO)
    for scan in capture_sphere_scans(driver):
        assert scan.joints_deg is not None  # the simulated controller reports them
        body = {
            "T_base_flange": as_nested_list(scan.T_base_flange),
            "motion": scan.motion,
            "profile_mm": profile_json(scan.profile_mm),
            "joints_deg": [float(v) for v in scan.joints_deg],
        }
        sessions.add_input(session, run.id, "sphere_scan", body, None)
    (hand_eye,) = sessions.solve_session(session, run.id, WHO)
    calibrations.activate(session, hand_eye.id, WHO, WHY)
    run = sessions.create_session(session, config.name, "stationary", {}, WHO)
    for sensor in config.stationary_sensors:
        capture = capture_stationary(driver, sensor.name)
        holes = find_target_holes(config, [capture])[sensor.name]
        body = {
            "T_base_flange": as_nested_list(capture.T_base_flange),
            "joints_deg": [float(v) for v in driver.read_joints()],
            "flex": {"hole_centres_px": as_nested_list(holes.px_flex)},
            "stationary": {"hole_centres_px": as_nested_list(holes.px_stationary)},
        }
        sessions.add_input(session, run.id, "target_capture", body, sensor.name)
    for made in sessions.solve_session(session, run.id, WHO):
        calibrations.activate(session, made.id, WHO, WHY)


def test_a_hand_eye_recalibration_keeps_the_robot_model_and_the_products(
    session: Session,
) -> None:
    station_id = get_station(session, load_station().name).id
    model, _ = robot_models.robot_model_in_force(session, station_id)
    assert model is not None and model.source == "identified"
    before = _judge(session, 1)
    _recalibrate(session, SimDriver(load_station(), demo.LINE_SEED))
    after = _judge(session, 2)
    # The robot model stays in force; the new hand-eye was solved through it.
    assert robot_models.robot_model_id_in_force(session, station_id) == model.id
    assert before["robot_model_id"] == after["robot_model_id"] == {model.id}
    flexible = calibrations.get_calibration(session, _flexible_in_force(session, station_id))
    assert flexible.kind == "flexible"
    assert flexible.inputs["robot_model_id"] == model.id
    assert flexible.inputs["flange_correction"] == ["recorded joints"] * 10
    assert robot_models.gauge_warnings(session, station_id) == []
    # The products read as before: the same parts move by a few hundredths of a mm.
    moved = np.linalg.norm(after["work"] - before["work"], axis=1)
    # Measured (seed 0, the 4 products' 48 flexible points each): moved median
    # 0.099 max 0.137 mm; mean |hybrid - CMM| 0.112 -> 0.114 mm; NOK 1 -> 1.
    assert np.median(moved) < 0.1 and moved.max() < 0.15
    assert after["mean_abs_vs_cmm_mm"] <= before["mean_abs_vs_cmm_mm"] + 0.01
    assert after["flexible_nok"] <= before["flexible_nok"]


def test_the_old_path_through_the_nominal_robot_loses_the_accuracy(session: Session) -> None:
    station_id = get_station(session, load_station().name).id
    before = _judge(session, 1)
    loss = robot_models.nominal_preview(session, station_id)["flange_difference_mm"]["median"]
    robot_models.back_to_nominal(session, station_id, WHO, "as before the robot layer", loss)
    _recalibrate(session, SimDriver(load_station(), demo.LINE_SEED))
    after = _judge(session, 2)
    assert after["robot_model_id"] == {None}
    moved = np.linalg.norm(after["work"] - before["work"], axis=1)
    assert np.median(moved) > 0.5  # the flexible points move by the loss stated
    assert loss == pytest.approx(1.055, abs=0.001)
    # Measured: loss 1.055 mm; moved median 1.026 max 1.604 mm; mean |hybrid - CMM|
    # 0.112 -> 0.479 mm; NOK 1 -> 17.
    assert after["mean_abs_vs_cmm_mm"] > before["mean_abs_vs_cmm_mm"] + 0.2
    assert after["flexible_nok"] > before["flexible_nok"] + 5


def _flexible_in_force(session: Session, station_id: int) -> int:
    flexible = next(s for s in sensors_of(session, station_id) if s.kind == "flexible")
    calibration_id = calibrations.active_calibration_id(session, flexible.id)
    assert calibration_id is not None
    return calibration_id
