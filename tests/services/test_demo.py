"""The demo store ``hvi run`` prepares: the simulated cell commissioned as the wizard would.

One store is commissioned for the module (20-45 s on a loaded 2-core machine, most
of it the simulator rendering the target images); tests that change it work on a copy.
"""

from __future__ import annotations

import shutil
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import delete, select

from backend.api.main import create_app
from backend.cli.line import run_line
from backend.services import calibrations, demo
from backend.services.keys import authenticate
from backend.services.stations import get_sensor, get_station, sensors_of
from backend.settings import Settings
from backend.sim.driver import SimDriver
from backend.station.config import load_station
from db.migrate import upgrade
from db.models import (
    ActivationEvent,
    ActiveCalibration,
    Calibration,
    CalibrationSession,
    SessionInput,
)
from db.session import make_engine, make_sessionmaker, transaction
from tests.utils.store import row_counts

STATION = "paper_cell"
#: The tables a second prepare on a commissioned store must leave as they are.
COUNTED = (Calibration, ActivationEvent, CalibrationSession, SessionInput)
#: Points of 58 a commissioned line's product must read OK: 56-58 measured on the first
#: 20 products (seed 0; 3-5 with the design poses in force, 51-57 without the robot
#: calibration), the rest NOK as the simulated parts' CMM results are.
MIN_OK_POINTS = 54


@dataclass(frozen=True)
class Commissioned:
    directory: Path
    store: demo.DemoStore
    progress: list[str]

    @property
    def url(self) -> str:
        return f"sqlite:///{self.directory / 'hvi.db'}"


def _prepare(url: str, progress: list[str]) -> demo.DemoStore:
    engine = make_engine(url)
    try:
        with transaction(make_sessionmaker(engine)) as session:
            return demo.prepare(session, demo.keys_path(url), SimDriver, progress=progress.append)
    finally:
        engine.dispose()


@pytest.fixture(scope="module")
def commissioned(tmp_path_factory: pytest.TempPathFactory) -> Commissioned:
    """A fresh store prepared once (read only: copy it with ``store_copy`` to change it)."""
    directory = tmp_path_factory.mktemp("demo")
    url = f"sqlite:///{directory / 'hvi.db'}"
    upgrade(url)
    progress: list[str] = []
    return Commissioned(directory, _prepare(url, progress), progress)


@pytest.fixture
def store_copy(commissioned: Commissioned, tmp_path: Path) -> str:
    """A copy of the commissioned store and its keys file; its URL."""
    for name in ("hvi.db", "demo-keys.txt"):
        shutil.copy2(commissioned.directory / name, tmp_path / name)
    return f"sqlite:///{tmp_path / 'hvi.db'}"


def test_a_fresh_store_is_commissioned_by_the_engine_from_captured_data(
    commissioned: Commissioned,
) -> None:
    store = commissioned.store
    config = load_station()
    names = [s.name for s in config.sensors]
    assert store.imported and store.keys_created and store.line_products == 0
    assert sorted(store.calibrated) == sorted(names)
    keys_file = demo.keys_path(commissioned.url)
    assert keys_file == commissioned.directory / "demo-keys.txt"
    assert stat.S_IMODE(keys_file.stat().st_mode) == 0o600
    engine = make_engine(commissioned.url)
    try:
        with make_sessionmaker(engine)() as session:
            station = get_station(session, STATION)
            active = {}
            for sensor in sensors_of(session, station.id):
                calibration_id = calibrations.active_calibration_id(session, sensor.id)
                assert calibration_id is not None, sensor.name
                active[sensor.name] = calibrations.get_calibration(session, calibration_id)
            assert set(active) == set(names)
            events = session.scalars(select(ActivationEvent)).all()
            assert {(e.who, e.why) for e in events} == {(demo.WHO, demo.COMMISSION_REASON)}
            # The hand-eye (Eq. 9-14) from the ten stripes, then the robot calibration
            # started from it, which is the flexible sensor's calibration in force.
            flexible = config.flexible_sensor.name
            robot = active[flexible]
            assert robot.kind == "robot" and robot.session_id is not None
            (hand_eye,) = session.scalars(
                select(Calibration).where(Calibration.kind == "flexible")
            ).all()
            assert len(hand_eye.inputs["scans"]) == 10
            assert all(len(s["profile_mm"]) > 100 for s in hand_eye.inputs["scans"])
            assert hand_eye.result["method"] == "default"
            # The sphere scans' RMS carries the robot's absolute-accuracy errors (0.25 mm
            # measured); the robot's identification explains them to the stripes' noise.
            assert hand_eye.residual_rms is not None and 0 < hand_eye.residual_rms < 0.5
            assert robot.residual_rms is not None and 0 < robot.residual_rms < 0.05
            assert robot.inputs["T_flange_sensor0"] == hand_eye.T
            assert len(robot.inputs["scans"]) >= 55 and robot.inputs["certified_distance_mm"] > 0
            chain = session.scalars(
                select(ActivationEvent)
                .where(ActivationEvent.sensor_id == robot.sensor_id)
                .order_by(ActivationEvent.id)
            ).all()
            assert [(e.activated_id, e.previous_id) for e in chain] == [
                (hand_eye.id, None),
                (robot.id, hand_eye.id),
            ]
            design = config.flexible_sensor.design_pose()
            for made in (hand_eye, robot):
                assert np.abs(np.asarray(made.T) - design).max() > 0.1  # not the drawing
            # Each stationary sensor (Eq. 15-23) from the holes found in its two images,
            # with the robot calibration's flange pose at the capture's recorded joints.
            for sensor in config.stationary_sensors:
                made = active[sensor.name]
                assert made.kind == "stationary" and made.session_id is not None
                assert made.inputs["hand_eye_calibration_id"] == robot.id
                assert made.inputs["flange_correction"] == "recorded joints"
                for view in ("flex", "stationary"):
                    assert len(made.inputs[view]["hole_centres_px"]) == len(
                        config.target.holes_front_mm
                    )
                    assert 0 < made.residuals[view] < 0.1  # reprojection RMS, px
                assert np.abs(np.asarray(made.T) - sensor.design_pose()).max() > 0.1
            assert {e.activated_id for e in events} == {c.id for c in active.values()} | {
                hand_eye.id
            }
    finally:
        engine.dispose()
    # One line per step: the start, the hand-eye, the robot, each target capture, the
    # stationary solve and the end; each solve states its residual.
    lines = commissioned.progress
    assert lines[0].startswith("commissioning the simulated cell (seed 0): 11 sensors")
    assert len(lines) == 4 + len(config.stationary_sensors) + 1
    assert "hand-eye" in lines[1] and f"residual RMS {hand_eye.residual_rms:.4f} mm" in lines[1]
    assert "robot" in lines[2] and f"residual RMS {robot.residual_rms:.4f} mm" in lines[2]
    assert "reprojection RMS" in lines[-2] and lines[-1].startswith("commissioned 11 sensors")


def test_a_second_prepare_creates_nothing(store_copy: str) -> None:
    before = row_counts(store_copy, *COUNTED)
    progress: list[str] = []
    again = _prepare(store_copy, progress)
    assert not again.imported and again.calibrated == () and not again.keys_created
    assert progress == []
    assert row_counts(store_copy, *COUNTED) == before


def test_only_sensors_without_a_calibration_in_force_are_commissioned(store_copy: str) -> None:
    engine = make_engine(store_copy)
    factory = make_sessionmaker(engine)
    try:
        with transaction(factory) as session:
            station = get_station(session, STATION)
            kept = get_sensor(session, station.id, "S01")
            recalibrated = calibrations.record_calibration(
                session, kept, np.eye(4).tolist(), inputs={}, result={}, residuals=[],
                residual_rms=None, warnings=[], who="technician",
            )  # fmt: skip
            calibrations.activate(session, recalibrated.id, "technician", "target recalibration")
            # S03 has none in force (as a sensor added to the station would).
            lost = get_sensor(session, station.id, "S03")
            first_id = calibrations.active_calibration_id(session, lost.id)
            session.execute(delete(ActiveCalibration).where(ActiveCalibration.sensor_id == lost.id))
            flexible_id = calibrations.active_calibration_id(
                session, get_sensor(session, station.id, load_station().flexible_sensor.name).id
            )
        progress: list[str] = []
        again = _prepare(store_copy, progress)
        assert again.calibrated == ("S03",)
        assert [line.split(":")[0].strip() for line in progress[1:-2]] == ["S03"]
        with transaction(factory) as session:
            assert calibrations.active_calibration_id(session, kept.id) == recalibrated.id
            made_id = calibrations.active_calibration_id(session, lost.id)
            assert made_id is not None and made_id != first_id
            made = calibrations.get_calibration(session, made_id)
            # Solved against the hand-eye in force, which stays; the same capture of the
            # same cell gives the same pose to the images' noise.
            assert made.inputs["hand_eye_calibration_id"] == flexible_id
            first = calibrations.get_calibration(session, first_id)
            assert np.abs(np.asarray(made.T) - np.asarray(first.T))[:3, 3].max() < 0.05
    finally:
        engine.dispose()


def test_a_later_start_keeps_the_users_calibration_and_renews_lost_keys(
    store_copy: str, commissioned: Commissioned
) -> None:
    engine = make_engine(store_copy)
    factory = make_sessionmaker(engine)
    keys_file = demo.keys_path(store_copy)
    made = commissioned.store
    try:
        with transaction(factory) as session:
            station = get_station(session, STATION)
            sensor = sensors_of(session, station.id)[1]
            recalibrated = calibrations.record_calibration(
                session, sensor, np.eye(4).tolist(), inputs={}, result={}, residuals=[],
                residual_rms=None, warnings=[], who="technician",
            )  # fmt: skip
            calibrations.activate(session, recalibrated.id, "technician", "target recalibration")
        keys_file.unlink()
        with transaction(factory) as session:
            again = demo.prepare(session, keys_file, SimDriver, progress=[].append)
            assert not again.imported and again.calibrated == () and again.keys_created
            assert calibrations.active_calibration_id(session, sensor.id) == recalibrated.id
            # The lost file's keys cannot be handed out again, so they no longer sign in.
            for role in ("plc", "quality", "technician"):
                assert authenticate(session, made.keys[role]) is None
                principal = authenticate(session, again.keys[role])
                assert principal is not None and principal.role == role
        assert stat.S_IMODE(keys_file.stat().st_mode) == 0o600
        keys_file.chmod(0o644)
        keys_file.write_text(f"plc={again.keys['plc']}\nquality=hvi_00000000_not-a-key\n")
        with transaction(factory) as session:
            renewed = demo.prepare(session, keys_file, SimDriver, progress=[].append)
        assert renewed.keys_created and renewed.keys["plc"] != again.keys["plc"]
        assert stat.S_IMODE(keys_file.stat().st_mode) == 0o600
    finally:
        engine.dispose()


def test_the_commissioned_cell_reads_the_lines_products_within_tolerance(
    store_copy: str, commissioned: Commissioned
) -> None:
    app = create_app(Settings(DATABASE_URL=store_copy))  # type: ignore[call-arg]
    try:
        with TestClient(app) as client:
            answers = run_line(
                client, commissioned.store.keys["plc"], seed=demo.LINE_SEED, count=3,
                every_s=60.0, sleep=lambda _: None,
            )  # fmt: skip
    finally:
        app.state.engine.dispose()
    assert len(answers) == 3
    for answer in answers:
        assert len(answer["points"]) == 58
        assert sum(p["ok"] for p in answer["points"]) >= MIN_OK_POINTS, answer["serial"]
        assert max(abs(d) for p in answer["points"] for d in p["deviation_mm"]) < 5.0
