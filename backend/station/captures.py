"""The station's capture procedures, on any :class:`~backend.station.driver.StationDriver`.

- :func:`capture_sphere_scans`: the flexible sensor's hand-eye data (section 4.2): the
  robot visits the sphere's taught scan poses (four translations, six rotations) and the
  flexible sensor takes one laser profile at each, kept with the reported flange pose and
  joints.
- :func:`capture_stationary`: one stationary sensor's data (section 3.2): the robot holds
  the target at the sensor's calibration pose; the flexible sensor images the front face,
  the stationary sensor the back face. :func:`find_target_holes` finds the holes in both
  images (:func:`backend.engine.holes.hole_centres_from_image`), each face seen from its
  +z side (:data:`~backend.station.config.FACE_TOWARD_CAMERA`).
- :func:`capture_product`: one product's raw readings: every stationary point, and every
  flexible point from its taught pose with the reported flange pose.
- :func:`capture_robot_scans`: the robot calibration's data: the robot visits the joints
  of a :class:`~backend.engine.robot_scan_plan.ScanPlan` (:data:`ROBOT_SCANS` of them by
  default), the flexible sensor takes a profile at each, and the sphere centre is fitted
  in the sensor frame.

Run on the simulated cell, a recording driver, or a replay, they give the same data.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.engine.drift_check import DriftPlan
from backend.engine.errors import InputError
from backend.engine.frames import FloatArray, transform_from_xyzabc
from backend.engine.holes import HoleOptions, hole_centres_from_image
from backend.engine.robot_calibration import RobotScan
from backend.engine.robot_scan_plan import ScanPlan
from backend.engine.sphere_fit import sphere_centre_from_profile
from backend.station.config import FACE_TOWARD_CAMERA, StationConfig
from backend.station.driver import StationDriver

#: Scans in a robot calibration's plan, by default.
ROBOT_SCANS = 60


@dataclass(frozen=True)
class SphereScan:
    """One scan: the reported flange pose, the kind of motion, the laser profile, and the
    joints the controller reported there (``None`` where a recording has none): a robot
    model in force takes the flange pose from them."""

    motion: str
    T_base_flange: FloatArray
    profile_mm: FloatArray
    joints_deg: FloatArray | None = None


@dataclass(frozen=True)
class StationaryCapture:
    """One stationary sensor's calibration capture."""

    sensor: str
    T_base_flange: FloatArray
    flex_image: NDArray[np.uint8]
    stationary_image: NDArray[np.uint8]


@dataclass(frozen=True)
class TargetHoles:
    """Hole centres (raw pixels) found in one stationary capture's two images."""

    px_flex: FloatArray
    px_stationary: FloatArray


@dataclass(frozen=True)
class PointCapture:
    """One feature point's raw reading (``T_base_flange`` only for flexible points)."""

    point: str
    sensor: str
    p_sensor_mm: FloatArray
    T_base_flange: FloatArray | None


def capture_sphere_scans(driver: StationDriver, sphere: str | None = None) -> list[SphereScan]:
    """Scan a sphere (default: the station's first) from its taught scan poses."""
    station = driver.station
    names = [s.name for s in station.spheres]
    if sphere is not None and sphere not in names:
        raise InputError(f"no sphere {sphere!r} in station {station.name!r}", "sphere")
    config = station.spheres[0 if sphere is None else names.index(sphere)]
    if not config.scan_poses:
        raise InputError(f"sphere {config.name} has no taught scan poses", "sphere")
    flex = station.flexible_sensor.name
    scans = []
    for pose in config.scan_poses:
        driver.move_to_pose(transform_from_xyzabc(pose.pose_xyzabc))
        T_base_flange = driver.read_flange_pose()
        joints = reported_joints(driver)
        scans.append(SphereScan(pose.motion, T_base_flange, driver.capture_profile(flex), joints))
    return scans


def reported_joints(driver: StationDriver) -> FloatArray | None:
    """The joints ``(6,)``, deg, the controller reports; ``None`` where a recording has none."""
    try:
        return np.asarray(driver.read_joints(), dtype=float)
    except InputError:
        return None


def capture_stationary(driver: StationDriver, sensor: str) -> StationaryCapture:
    """The target capture that calibrates stationary sensor ``sensor``."""
    station = driver.station
    config = station.sensor(sensor)
    if config.kind != "stationary":
        raise InputError(f"{sensor} is not a stationary sensor", "sensor")
    driver.move_to_pose(config.calibration_pose())
    T_base_flange = driver.read_flange_pose()
    flex_image = driver.capture_image(station.flexible_sensor.name)
    return StationaryCapture(sensor, T_base_flange, flex_image, driver.capture_image(sensor))


def find_target_holes(
    station: StationConfig, captures: Sequence[StationaryCapture]
) -> dict[str, TargetHoles]:
    """The hole centres of every stationary capture (front face by flex, back by sensor)."""
    target = station.target
    flex = station.flexible_sensor
    options = HoleOptions(face_toward_camera=FACE_TOWARD_CAMERA)
    out = {}
    for capture in captures:
        sensor = station.sensor(capture.sensor)
        px_flex = hole_centres_from_image(
            capture.flex_image,
            flex.K_array(),
            flex.dist_array(),
            target.holes_front_mm,
            "flex.image",
            options,
        ).centres_px
        px_stat = hole_centres_from_image(
            capture.stationary_image,
            sensor.K_array(),
            sensor.dist_array(),
            target.holes_back_mm,
            "stationary.image",
            options,
        ).centres_px
        out[capture.sensor] = TargetHoles(px_flex, px_stat)
    return out


def capture_product(driver: StationDriver) -> list[PointCapture]:
    """Every feature point of the part in the fixture: stationary ones first (the RPS
    points fix the work frame before the robot moves), then flexible ones in station order."""
    station = driver.station
    kinds = {s.name: s.kind for s in station.sensors}
    stationary = [p for p in station.points if kinds[p.sensor] == "stationary"]
    flexible = [p for p in station.points if kinds[p.sensor] == "flexible"]
    readings = {
        p.name: PointCapture(p.name, p.sensor, driver.measure_point(p.name), None)
        for p in stationary
    }
    for p in flexible:
        assert p.taught_pose_xyzabc is not None  # guaranteed by StationConfig
        driver.move_to_pose(transform_from_xyzabc(p.taught_pose_xyzabc))
        T = driver.read_flange_pose()
        readings[p.name] = PointCapture(p.name, p.sensor, driver.measure_point(p.name), T)
    return [readings[p.name] for p in station.points]


def capture_robot_scans(
    driver: StationDriver, plan: ScanPlan | DriftPlan, skipped: list[int] | None = None
) -> list[RobotScan]:
    """Scan the spheres from a robot calibration plan's (or a drift check's) joints.

    At each planned joint set the robot moves (``move_to_joints``), the flexible sensor
    takes a laser profile and the sphere centre is fitted to it in the sensor frame
    (:func:`backend.engine.sphere_fit.sphere_centre_from_profile`, the sensor's laser plane,
    the sphere's radius). The joints recorded are those the driver reads back
    (``read_joints``). A scan whose stripe the fit
    refuses (sphere not hit, stripe at the rim) is left out and its plan index appended to
    ``skipped``; the identification then refuses too few scans by itself.
    """
    station = driver.station
    flex = station.flexible_sensor
    radius = {s.name: s.radius_mm for s in station.spheres}
    for k, name in enumerate(plan.spheres):
        if name not in radius:
            raise InputError(
                f"no sphere {name!r} in station {station.name!r}", f"plan.spheres[{k}]"
            )
    scans = []
    for k, (q, name) in enumerate(zip(plan.joints_deg, plan.spheres, strict=True)):
        driver.move_to_joints(q)
        joints = np.asarray(driver.read_joints(), dtype=float)
        profile = driver.capture_profile(flex.name)
        try:
            fit = sphere_centre_from_profile(
                profile,
                radius[name],
                laser_plane=flex.laser_plane.as_tuple(),
                field=f"scans[{k}].profile_mm",
            )
        except InputError:
            if skipped is not None:
                skipped.append(k)
            continue
        scans.append(RobotScan(name, joints, fit.centre_mm))
    return scans
