"""Robot calibration sessions on the store: plan, scans, solve, and Eq. 23 with the
calibrated robot.

A seeded simulated paper cell gives the truth: the robot's real geometry (kinematic
errors and joint compliance), the hand-eye, the sphere centres, a stationary sensor's
mount and the target. Scans and target views are synthesised exactly from it (no noise),
so the only difference between two stationary solves is the flange pose each takes.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import pytest
from sqlalchemy.orm import Session

from backend.engine.frames import (
    FloatArray,
    as_nested_list,
    invert,
    transform_from_xyzabc,
    transform_points,
)
from backend.engine.kinematics import chain_from_config
from backend.engine.robot_scan_plan import ScanPlan, plan_scans
from backend.services import calibrations, sessions
from backend.services.errors import ConflictError, InvalidError
from backend.services.stations import get_sensor, get_station, import_station, spec_from_config
from backend.sim.cell import CellTruth, SimParams, SimulatedCell
from backend.station.config import load_station
from db.session import make_engine, make_sessionmaker
from tests.utils.seed import record_pose

STATION = load_station()
SEED = 5
SENSOR = "S03"
N_SCANS = 40


@functools.cache
def truth() -> CellTruth:
    return SimulatedCell(STATION, SEED, SimParams()).truth


@functools.cache
def plan() -> ScanPlan:
    flex = STATION.flexible_sensor
    return plan_scans(
        chain_from_config(STATION.robot),
        flex.design_pose(),
        [(s.name, np.asarray(s.centre_base_mm), s.radius_mm) for s in STATION.spheres],
        flex.laser_plane.as_tuple(),
        flex.standoff_mm,
        n_scans=N_SCANS,
        seed=1,
        n_candidates=200,
    )


def exact_scans() -> list[dict[str, Any]]:
    """The plan's scans as the true robot and sensor see them: sphere centres (sensor)."""
    t, p = truth(), plan()
    T_true = t.robot.flange_poses(p.joints_deg) @ t.T_flange_flex
    return [
        {
            "sphere": sphere,
            "joints_deg": [float(v) for v in q],
            "centre_mm": [
                float(v) for v in transform_points(invert(T), t.sphere_centres_base_mm[sphere])
            ],
        }
        for q, sphere, T in zip(p.joints_deg, p.spheres, T_true, strict=True)
    ]


def certified_distance() -> float:
    c = truth().sphere_centres_base_mm
    return float(np.linalg.norm(c["sphere1"] - c["sphere2"]))


def _project(T_cam_face: FloatArray, holes: Any, K: FloatArray, dist: FloatArray) -> list[Any]:
    h = np.asarray(holes, dtype=float)
    points = np.column_stack([h[:, :2], np.zeros(len(h))])
    p = transform_points(T_cam_face, points)
    uv, _ = cv2.projectPoints(p, np.zeros(3), np.zeros(3), K, dist)
    return [[float(u), float(v)] for u, v in uv.reshape(-1, 2)]


def target_capture(with_joints: bool) -> dict[str, Any]:
    """The target over ``SENSOR`` at its calibration pose, seen exactly by both cameras
    from where the true robot holds it; the flange pose the controller reports."""
    t = truth()
    nominal = chain_from_config(STATION.robot)
    q = nominal.inverse(STATION.sensor(SENSOR).calibration_pose(), STATION.robot.home_deg)
    T_reported = nominal.flange_pose(q)
    T_true = t.robot.flange_poses(q[None])[0]
    target = STATION.target
    flex, stat = STATION.flexible_sensor, STATION.sensor(SENSOR)
    T_sensor_back = (
        invert(t.T_base_sensor[SENSOR]) @ T_true @ t.T_flange_flex @ t.T_flex_front @ t.T_front_back
    )
    body: dict[str, Any] = {
        "T_base_flange": as_nested_list(T_reported),
        "flex": {
            "hole_centres_px": _project(
                t.T_flex_front, target.holes_front_mm, flex.K_array(), flex.dist_array()
            )
        },
        "stationary": {
            "hole_centres_px": _project(
                T_sensor_back, target.holes_back_mm, stat.K_array(), stat.dist_array()
            )
        },
    }
    if with_joints:
        body["joints_deg"] = [float(v) for v in q]
    return body


@pytest.fixture
def session(migrated_url: str) -> Iterator[Session]:
    engine = make_engine(migrated_url)
    with make_sessionmaker(engine)() as s:
        import_station(s, spec_from_config(STATION))
        yield s
    engine.dispose()


def _sensor(session: Session, name: str) -> Any:
    return get_sensor(session, get_station(session, STATION.name).id, name)


def _robot_calibration(session: Session) -> int:
    run = sessions.create_session(session, STATION.name, "robot", {}, "tech")
    for scan in exact_scans():
        sessions.add_robot_scan(session, run.id, scan)
    (made,) = sessions.solve_session(session, run.id, "tech", certified_distance())
    return int(made.id)


def _stationary(session: Session, capture: dict[str, Any]) -> Any:
    run = sessions.create_session(session, STATION.name, "stationary", {}, "tech")
    sessions.add_input(session, run.id, "target_capture", capture, SENSOR)
    (made,) = sessions.solve_session(session, run.id, "tech")
    return made


def _rigid_fit(P: FloatArray, Q: FloatArray) -> FloatArray:
    """The rigid transform taking points ``P`` (N, 3) onto ``Q`` (least squares)."""
    pc, qc = P.mean(axis=0), Q.mean(axis=0)
    U, _, Vt = np.linalg.svd((P - pc).T @ (Q - qc))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    G = np.eye(4)
    G[:3, :3], G[:3, 3] = R, qc - R @ pc
    return G


def _flexible_poses(robot: Any | None, T_flange_sensor: FloatArray) -> FloatArray:
    """``T_base_flex`` at every flexible point's taught pose: the calibrated robot's, or
    (``robot`` None) the controller's nominal report."""
    nominal = chain_from_config(STATION.robot)
    q = np.array(
        [
            nominal.inverse(transform_from_xyzabc(p.taught_pose_xyzabc), STATION.robot.home_deg)
            for p in STATION.points
            if p.taught_pose_xyzabc is not None
        ]
    )
    flange = nominal.flange_poses(q) if robot is None else robot.flange_poses_from_joints(q)
    return np.asarray(flange @ T_flange_sensor), q


def test_eq23_takes_the_calibrated_robots_flange_pose(session: Session) -> None:
    t = truth()
    flex = _sensor(session, "flex")
    plain = record_pose(session, flex, t.T_flange_flex, who="test")
    calibrations.activate(session, plain.id, "test", "the true hand-eye, nominal robot")
    uncorrected = _stationary(session, target_capture(with_joints=True))
    assert "flange_correction" not in uncorrected.inputs

    robot_id = _robot_calibration(session)
    calibration = calibrations.get_calibration(session, robot_id)
    assert calibration.kind == "robot" and calibration.sensor_id == flex.id
    assert calibration.result["residual_rms_mm"] < 0.01
    # The answer carries the model selection and the held-out verdict (issue 20).
    result = calibration.result
    assert result["terms"][0] == "geometry" and result["held_out_folds"] == 5
    assert result["held_out_rms_mm"] < result["mismatch_threshold_mm"]
    assert result["model_mismatch"] is False
    assert [e["family"] for e in result["model_selection"]] == ["transmission.1", "transmission.2"]
    assert result["robot"]["held_out_rms_mm"] == result["held_out_rms_mm"]
    robot = calibrations.robot_calibration_of(calibration)
    assert robot is not None
    calibrations.activate(session, robot_id, "test", "robot calibrated")
    corrected = _stationary(session, target_capture(with_joints=True))
    by_ik = _stationary(session, target_capture(with_joints=False))

    # The identified robot is the true one up to where its base frame sits (sphere scans
    # cannot tell): G maps the calibrated base frame into the true one.
    T_cal, q = _flexible_poses(robot, robot.T_flange_sensor)
    T_true = t.robot.flange_poses(q) @ t.T_flange_flex
    G = _rigid_fit(T_cal[:, :3, 3], T_true[:, :3, 3])
    true_sensor = t.T_base_sensor[SENSOR]
    T_a, T_b, T_c = (np.asarray(c.T) for c in (uncorrected, corrected, by_ik))
    # Uncorrected, the robot's absolute error at the calibration pose enters Eq. 23; with
    # the calibrated robot the sensor lands where it is in that robot's base frame.
    assert np.linalg.norm(T_a[:3, 3] - true_sensor[:3, 3]) > 0.5
    expected = invert(G) @ true_sensor
    assert np.linalg.norm(T_b[:3, 3] - expected[:3, 3]) < 0.05
    assert np.linalg.norm(T_b[:3, 3] - T_a[:3, 3]) > 0.5
    assert np.linalg.norm(T_c[:3, 3] - T_b[:3, 3]) < 1e-3  # same from the reported pose

    # What inspection needs: the stationary sensor and the flexible sensor at each taught
    # pose placed consistently (a frame-free measure: their relative pose).
    def relative_error_mm(T_base_sensor: FloatArray, T_base_flex: FloatArray) -> float:
        rel = invert(T_base_sensor) @ T_base_flex
        true_rel = invert(true_sensor) @ T_true
        return float(np.median(np.linalg.norm(rel[:, :3, 3] - true_rel[:, :3, 3], axis=1)))

    nominal_flex, _ = _flexible_poses(None, t.T_flange_flex)
    before = relative_error_mm(T_a, nominal_flex)
    after = relative_error_mm(T_b, T_cal)
    print(f"relative pose error median: nominal {before:.3f} mm, calibrated robot {after:.4f} mm")
    assert before > 1.0 and after < 0.05 * before, (before, after)

    assert corrected.inputs["hand_eye_calibration_id"] == robot_id
    assert corrected.inputs["flange_correction"] == "recorded joints"
    assert by_ik.inputs["flange_correction"].startswith("nominal inverse kinematics")
    reported = np.asarray(corrected.inputs["T_base_flange_reported"])
    moved = np.asarray(corrected.inputs["T_base_flange"])[:3, 3] - reported[:3, 3]
    assert np.linalg.norm(moved) > 0.5


def test_robot_sessions_refuse_what_they_cannot_use(session: Session) -> None:
    run = sessions.create_session(session, STATION.name, "robot", {}, "tech")
    scan = exact_scans()[0]
    with pytest.raises(ConflictError, match="add robot scans"):
        sessions.solve_session(session, run.id, "tech", 1700.0)
    with pytest.raises(InvalidError) as info:
        sessions.add_robot_scan(session, run.id, {**scan, "sphere": "sphere9"})
    assert info.value.field == "sphere"
    bent = [*scan["joints_deg"][:2], 400.0, *scan["joints_deg"][3:]]
    with pytest.raises(InvalidError) as info:
        sessions.add_robot_scan(session, run.id, {**scan, "joints_deg": bent})
    assert info.value.field == "joints_deg[2]"
    sessions.add_robot_scan(session, run.id, scan)
    for distance, field in [(None, "certified_distance_mm"), (-1.0, "certified_distance_mm")]:
        with pytest.raises(InvalidError) as info:
            sessions.solve_session(session, run.id, "tech", distance)
        assert info.value.field == field
    flexible = sessions.create_session(session, STATION.name, "flexible", {}, "tech")
    with pytest.raises(InvalidError) as info:
        sessions.solve_session(session, flexible.id, "tech", 1700.0)
    assert info.value.field == "certified_distance_mm"
    with pytest.raises(ConflictError) as conflict:
        sessions.add_robot_scan(session, flexible.id, scan)
    assert conflict.value.field == "kind"
    with pytest.raises(ConflictError):
        sessions.add_input(session, run.id, "sphere_scan", {}, None)
    with pytest.raises(InvalidError) as info:
        record_pose(session, _sensor(session, SENSOR), np.eye(4), who="test", kind="robot")
    assert info.value.field == "kind"
