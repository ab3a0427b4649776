"""A noise-free simulated cell recovers its own truth exactly through the engine."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from backend.engine.frames import rotation_between_deg
from backend.engine.sphere_fit import sphere_centre_from_profile
from backend.sim.cell import CellTruth, SimParams
from backend.sim.driver import SimDriver
from backend.sim.render import true_hole_centres_px
from backend.sim.study import (
    CellCalibration,
    calibrate,
    hybrid_work_points,
    run_study,
    sphere_centres,
)
from backend.station.captures import (
    StationaryCapture,
    TargetHoles,
    capture_product,
    capture_sphere_scans,
    capture_stationary,
    find_target_holes,
)
from backend.station.config import StationConfig, load_station

FULL = load_station().with_image_scale(0.25)
#: Three stationary sensors (the RPS ones) are enough to check the chain, and faster.
RPS_SENSORS = {FULL.rps_point(role).sensor for role in "ABC"}
#: Coarser anti-aliasing keeps the rendering fast; hole centres stay within 0.03 px.
NOISE_FREE = replace(SimParams.noise_free(), image_supersample=4)


@pytest.fixture(scope="module")
def cell() -> SimDriver:
    return SimDriver(FULL, 21, NOISE_FREE)


def test_sphere_centres_are_exact(cell: SimDriver) -> None:
    sphere = FULL.spheres[0]
    for scan in capture_sphere_scans(cell):
        T_sensor_base = np.linalg.inv(scan.T_base_flange @ cell.cell.truth.T_flange_flex)
        c_true = T_sensor_base[:3, :3] @ cell.cell.truth.sphere_centres_base_mm[sphere.name]
        c_true = c_true + T_sensor_base[:3, 3]
        fit = sphere_centre_from_profile(
            scan.profile_mm,
            sphere.radius_mm,
            laser_plane=FULL.flexible_sensor.laser_plane.as_tuple(),
        )
        np.testing.assert_allclose(fit.centre_mm, c_true, atol=1e-6)


def _exact_holes(driver: SimDriver, captures: list[StationaryCapture]) -> dict[str, TargetHoles]:
    """The true raw-image hole centres of each capture (no image processing)."""
    station = driver.station
    out = {}
    for capture in captures:
        driver.move_to_pose(capture.T_base_flange)
        px = []
        for sensor, holes in (
            (station.flexible_sensor.name, station.target.holes_front_mm),
            (capture.sensor, station.target.holes_back_mm),
        ):
            config = station.sensor(sensor)
            T_sensor_face = driver.cell.target_face_pose(sensor)
            px.append(
                true_hole_centres_px(
                    config.K_array(), config.dist_array(), T_sensor_face, np.asarray(holes)
                )
            )
        out[capture.sensor] = TargetHoles(px[0], px[1])
    return out


def _assert_hand_eye(calibration: CellCalibration, truth: CellTruth) -> None:
    he = calibration.T_flange_flex
    np.testing.assert_allclose(he[:3, 3], truth.T_flange_flex[:3, 3], atol=1e-5)
    assert rotation_between_deg(he[:3, :3], truth.T_flange_flex[:3, :3]) < 1e-6


@pytest.mark.parametrize("method", ["paper", "default"])
def test_exact_pixels_recover_the_truth_without_distortion(method: str) -> None:
    undistorted = FULL.model_copy(
        update={"sensors": tuple(s.model_copy(update={"dist": (0.0,) * 5}) for s in FULL.sensors)}
    )
    driver = SimDriver(undistorted, 22, NOISE_FREE)
    scans = capture_sphere_scans(driver)
    captures = [
        StationaryCapture(
            s,
            undistorted.sensor(s).calibration_pose(),
            np.zeros((1, 1), np.uint8),
            np.zeros((1, 1), np.uint8),
        )
        for s in sorted(RPS_SENSORS)
    ]
    holes = _exact_holes(driver, captures)
    calibration = calibrate(
        undistorted, scans, sphere_centres(undistorted, scans), captures, holes, method
    )
    _assert_hand_eye(calibration, driver.cell.truth)
    for name in RPS_SENSORS:
        np.testing.assert_allclose(
            calibration.T_base_sensor(name), driver.cell.truth.T_base_sensor[name], atol=1e-5
        )


def test_whole_chain_recovers_the_truth(cell: SimDriver) -> None:
    truth = cell.cell.truth
    scans = capture_sphere_scans(cell)
    captures = [capture_stationary(cell, s) for s in sorted(RPS_SENSORS)]
    centres = sphere_centres(FULL, scans)
    exact = calibrate(FULL, scans, centres, captures, _exact_holes(cell, captures), "default")
    _assert_hand_eye(exact, truth)
    for name in RPS_SENSORS:
        np.testing.assert_allclose(exact.T_base_sensor(name), truth.T_base_sensor[name], atol=1e-5)
    # The paper's Eq. 15-19 take the raw pixels as ideal: the lens distortion biases them.
    paper = calibrate(FULL, scans, centres, captures, _exact_holes(cell, captures), "paper")
    _assert_hand_eye(paper, truth)
    for name in RPS_SENSORS:
        error = paper.T_base_sensor(name)[:3, 3] - truth.T_base_sensor[name][:3, 3]
        assert 0.01 < np.linalg.norm(error) < 5.0

    # From the rendered images the hole centres are good to a few hundredths of a pixel.
    imaged = calibrate(FULL, scans, centres, captures, find_target_holes(FULL, captures), "default")
    for name in RPS_SENSORS:
        error = imaged.T_base_sensor(name)[:3, 3] - truth.T_base_sensor[name][:3, 3]
        assert np.linalg.norm(error) < 0.15

    # A product in the work frame: the hybrid system reads exactly what the CMM reads.
    fewer = FULL.model_copy(
        update={
            "points": tuple(p for p in FULL.points if p.sensor in RPS_SENSORS or p.sensor == "flex")
        }
    )
    cell.load_product("T-1", 3)
    readings = capture_product(SimDriverView(cell, fewer))
    cell.unload_product()
    cmm = cell.cell.cmm_measure("T-1", 3)
    expected = np.array([cmm[p.name] for p in fewer.points])
    for workpiece_method in ("penalty", "so3"):
        hybrid = hybrid_work_points(fewer, exact, readings, workpiece_method)
        np.testing.assert_allclose(hybrid, expected, atol=1e-5)


class SimDriverView(SimDriver):
    """The same simulated cell seen through a station with fewer points."""

    def __init__(self, driver: SimDriver, station: StationConfig) -> None:
        self.cell = driver.cell
        self._station = station

    @property
    def station(self) -> StationConfig:
        return self._station


def test_noise_free_study_has_no_deviations() -> None:
    station = FULL.model_copy(
        update={
            "sensors": tuple(
                s for s in FULL.sensors if s.kind == "flexible" or s.name in RPS_SENSORS
            ),
            "points": tuple(
                p for p in FULL.points if p.sensor == "flex" or p.sensor in RPS_SENSORS
            ),
        }
    )
    report = run_study(5, 3, 4, methods=("default",), station=station, params=NOISE_FREE)
    after = report["methods"]["default"]["after"]
    deviations = np.array([v["mean_deviation_mm"] for v in after["per_vector"]])
    # What is left: the small calibration error seen from parts seated 0.2 mm apart.
    assert np.abs(deviations).max() < 1e-3
    before = report["methods"]["default"]["before"]
    # Rendered holes: the calibration is good to about 0.1 mm, the offsets take it out.
    assert np.abs([v["mean_deviation_mm"] for v in before["per_vector"]]).max() < 0.5
    assert after["deviation_bins"][0]["count"] == len(after["per_vector"])
