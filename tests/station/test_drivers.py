"""The StationDriver protocol through the file driver: a recording replays the same data.

The recordings are made by :class:`FileRecorder` (a :class:`DriverProxy`) around the one
real driver there is to record, the simulated cell. The checks every driver passes
(:func:`assert_gives_the_session`, :func:`assert_refuses_what_the_cell_cannot_do`) are
run on the simulator itself by tests/sim/test_driver.py.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

from backend.engine.errors import InputError
from backend.engine.frames import transform_from_xyzabc
from backend.sim.cell import SimParams
from backend.sim.driver import SimDriver
from backend.station.captures import (
    PointCapture,
    SphereScan,
    StationaryCapture,
    capture_product,
    capture_sphere_scans,
    capture_stationary,
)
from backend.station.config import load_station
from backend.station.driver import StationDriver
from backend.station.file_driver import (
    FileDriver,
    FileRecorder,
    read_profile_csv,
    write_profile_csv,
)

STATION = load_station().with_image_scale(0.25)
PARAMS = replace(SimParams(), image_supersample=4)
SEED = 9
SENSOR = STATION.stationary_sensors[2].name


@dataclass(frozen=True)
class Session:
    scans: list[SphereScan]
    stationary: StationaryCapture
    product: list[PointCapture]


def _session(calibration: StationDriver, product: StationDriver) -> Session:
    return Session(
        capture_sphere_scans(calibration),
        capture_stationary(calibration, SENSOR),
        capture_product(product),
    )


def record_session(root: Path) -> Session:
    """One calibration session (``root/calibration``) and one product (``root/product``),
    recorded from the simulated cell of ``SEED``."""
    driver = SimDriver(STATION, SEED, PARAMS)
    calibration = FileRecorder(driver, root / "calibration")
    driver.load_product("R-1", 1)
    return _session(calibration, FileRecorder(driver, root / "product"))


def assert_is_the_station_driver(drivers: tuple[StationDriver, StationDriver]) -> None:
    assert all(isinstance(d, StationDriver) for d in drivers)
    assert drivers[0].station.name == "paper_cell"


def assert_gives_the_session(
    drivers: tuple[StationDriver, StationDriver], expected: Session
) -> None:
    """The calibration and product drivers give the recorded session."""
    got = _session(*drivers)
    assert [s.motion for s in got.scans] == [s.motion for s in expected.scans]
    for a, b in zip(got.scans, expected.scans, strict=True):
        np.testing.assert_allclose(a.T_base_flange, b.T_base_flange, atol=1e-5)
        np.testing.assert_array_equal(np.isnan(a.profile_mm), np.isnan(b.profile_mm))
        np.testing.assert_allclose(a.profile_mm, b.profile_mm, atol=1e-6)
        assert np.sum(np.isfinite(a.profile_mm[:, 0])) > 50
    np.testing.assert_allclose(
        got.stationary.T_base_flange, expected.stationary.T_base_flange, atol=1e-5
    )
    np.testing.assert_array_equal(got.stationary.flex_image, expected.stationary.flex_image)
    np.testing.assert_array_equal(
        got.stationary.stationary_image, expected.stationary.stationary_image
    )
    assert got.stationary.flex_image.dtype == np.uint8
    assert got.stationary.flex_image.shape == (240, 320)
    assert [r.point for r in got.product] == [p.name for p in STATION.points]
    for x, y in zip(got.product, expected.product, strict=True):
        np.testing.assert_allclose(x.p_sensor_mm, y.p_sensor_mm, atol=1e-6)
        assert (x.T_base_flange is None) == (y.T_base_flange is None) == (x.sensor != "flex")


def assert_refuses_what_the_cell_cannot_do(
    drivers: tuple[StationDriver, StationDriver],
) -> None:
    """Unknown sensors and points, unreachable or malformed poses and joints: each refused
    on its field."""
    calibration, product = drivers
    calibration.move_to_pose(transform_from_xyzabc(STATION.spheres[0].scan_poses[0].pose_xyzabc))
    cases = [
        (lambda: calibration.capture_profile("S99"), "sensor"),
        (lambda: calibration.capture_image("nope"), "sensor"),
        (lambda: product.measure_point("P99"), "point"),
        (
            lambda: calibration.move_to_pose(transform_from_xyzabc([5000, 0, 0, 0, 0, 0])),
            "T_base_flange",
        ),
        (lambda: calibration.move_to_pose(np.eye(3)), "T_base_flange"),
        (lambda: calibration.move_to_joints(np.array([0.0, 1.0])), "joints_deg"),
    ]
    for call, field in cases:
        with pytest.raises(InputError) as info:
            call()
        assert info.value.field == field


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Session]:
    root = tmp_path_factory.mktemp("recording")
    return root, record_session(root)


@pytest.fixture
def replay(recorded: tuple[Path, Session]) -> tuple[StationDriver, StationDriver]:
    """The recording's calibration and product replayed by file drivers."""
    root = recorded[0]
    return FileDriver(root / "calibration", STATION), FileDriver(root / "product", STATION)


def test_the_file_driver_is_a_station_driver(replay: tuple[StationDriver, StationDriver]) -> None:
    assert_is_the_station_driver(replay)


def test_the_file_driver_gives_the_recorded_session(
    replay: tuple[StationDriver, StationDriver], recorded: tuple[Path, Session]
) -> None:
    assert_gives_the_session(replay, recorded[1])


def test_the_file_driver_refuses_what_the_cell_cannot_do(
    replay: tuple[StationDriver, StationDriver],
) -> None:
    assert_refuses_what_the_cell_cannot_do(replay)


def test_replay_by_joint_angles(tmp_path: Path) -> None:
    q = np.array(STATION.robot.home_deg, dtype=float) + np.array([10, 5, -5, 0, 10, 0])
    recorder = FileRecorder(SimDriver(STATION, 1, PARAMS), tmp_path)
    recorder.move_to_joints(q)
    pose = recorder.read_flange_pose()
    replay = FileDriver(tmp_path, STATION)
    replay.move_to_joints(q)
    np.testing.assert_allclose(replay.read_flange_pose(), pose, atol=1e-5)
    with pytest.raises(InputError, match="no recorded step") as info:
        replay.move_to_joints(q + 1.0)
    assert info.value.field == "joints_deg"


def test_file_driver_refuses_bad_recordings(tmp_path: Path) -> None:
    with pytest.raises(InputError) as info:
        FileDriver(tmp_path)
    assert info.value.field == "directory"
    step = tmp_path / "steps" / "001"
    step.mkdir(parents=True)
    (step / "pose.txt").write_text("1 2 three\n")
    with pytest.raises(InputError, match="6 numbers"):
        FileDriver(tmp_path, STATION)
    (step / "pose.txt").write_text("1000 0 1000 0 90 0\n")
    (step / "flex.csv").write_text("u,v\n1,2\n")
    (step / "flex.png").write_bytes(b"not a png")
    driver = FileDriver(tmp_path, STATION)
    with pytest.raises(InputError) as info:
        driver.read_flange_pose()
    assert "before the first robot move" in info.value.message
    driver.move_to_pose(transform_from_xyzabc([1000, 0, 1000, 0, 90, 0]))
    with pytest.raises(InputError, match="header x,y,z"):
        driver.capture_profile("flex")
    with pytest.raises(InputError, match="no image from flex"):
        driver.capture_image("flex")
    with pytest.raises(InputError, match="no profile from S01"):
        driver.capture_profile("S01")
    with pytest.raises(InputError, match="no reading of P01") as info:
        driver.measure_point("P01")
    assert info.value.field == "point"


def test_profile_csv_round_trip(tmp_path: Path) -> None:
    profile = np.array([[1.0, 2.0, 250.0], [np.nan] * 3, [-1.5, 0.25, 249.125]])
    write_profile_csv(tmp_path / "p.csv", profile)
    assert (tmp_path / "p.csv").read_text().splitlines()[2] == ",,"
    np.testing.assert_array_equal(read_profile_csv(tmp_path / "p.csv"), profile)


def test_joints_are_read_recorded_and_replayed(tmp_path: Path) -> None:
    sim = SimDriver(STATION, 2, PARAMS)
    q = np.array(STATION.robot.home_deg, dtype=float) + np.array([-8, 4, 3, 5, -6, 12])
    sim.move_to_joints(q)
    recorder = FileRecorder(sim, tmp_path)
    pose = transform_from_xyzabc(STATION.spheres[0].scan_poses[0].pose_xyzabc)
    recorder.move_to_pose(pose)  # a pose move records the joints the controller chose too
    recorded = np.loadtxt(tmp_path / "steps" / "001" / "joints.txt")
    np.testing.assert_allclose(recorded, sim.read_joints(), atol=1e-6)
    # The nominal model of the recorded joints is the recorded pose.
    replay = FileDriver(tmp_path, STATION)
    replay.move_to_pose(pose)
    np.testing.assert_allclose(replay.read_joints(), recorded, atol=1e-6)
    replay.move_to_joints(recorded)
    np.testing.assert_allclose(replay.read_flange_pose(), recorder.read_flange_pose(), atol=1e-5)


def test_file_driver_without_recorded_joints_says_so(tmp_path: Path) -> None:
    step = tmp_path / "steps" / "001"
    step.mkdir(parents=True)
    (step / "pose.txt").write_text("1000 0 1000 0 90 0\n")
    driver = FileDriver(tmp_path, STATION)
    with pytest.raises(InputError, match="before the first robot move") as info:
        driver.read_joints()
    assert info.value.field == "joints_deg"
    driver.move_to_pose(transform_from_xyzabc([1000, 0, 1000, 0, 90, 0]))
    with pytest.raises(InputError, match="no joint angles were recorded") as info:
        driver.read_joints()
    assert info.value.field == "joints_deg"
    # Recording from such a replay keeps going without joints.
    recorder = FileRecorder(driver, tmp_path / "again")
    recorder.move_to_pose(transform_from_xyzabc([1000, 0, 1000, 0, 90, 0]))
    assert not (tmp_path / "again" / "steps" / "001" / "joints.txt").exists()
