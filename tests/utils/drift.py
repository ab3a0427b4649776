"""A robot model in force with known errors and a warmed truth of it, for the drift check's
engine and service tests: noise-free scans put each sphere centre exactly where the truth
sees it."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from backend.engine.drift_check import DriftPlan, drifted_chain
from backend.engine.frames import FloatArray, invert
from backend.engine.kinematics import chain_from_config
from backend.engine.robot_calibration import RobotCalibration, RobotScan
from backend.station.config import load_station, station_from_dict

STATION = load_station()
NOMINAL = chain_from_config(STATION.robot)
FLEX = STATION.flexible_sensor
RADII = {s.name: s.radius_mm for s in STATION.spheres}
ZEROS = np.array([0.012, -0.008, 0.015, -0.006, 0.010, 0.007])
GROWTH = 150e-6
OFFSET = np.array([0.05, -0.03, 0.02])


def robot_in_force() -> RobotCalibration:
    """The nominal chain with fixed origin and zero errors, gravity compliance, the
    station's spheres and the design hand-eye."""
    rng = np.random.default_rng(4)
    origins = NOMINAL.T_parent_joint.copy()
    origins[:, :3, 3] += rng.normal(0.0, 0.4, (6, 3))
    chain = replace(
        NOMINAL,
        T_parent_joint=origins,
        zero_offsets_deg=NOMINAL.zero_offsets_deg + rng.normal(0.0, 0.04, 6),
    )
    compliance = np.zeros((6, 3))
    compliance[1:3, :] = [[20.0, 25.0, 30.0], [40.0, 35.0, 30.0]]
    return RobotCalibration(
        nominal=NOMINAL,
        chain=chain,
        T_flange_sensor=FLEX.design_pose(),
        sphere_centres_base_mm={
            s.name: np.asarray(s.centre_base_mm, dtype=float) for s in STATION.spheres
        },
        kept=["A2.x"],
        dropped=["+1.00 A1.y"],
        singular_values=np.ones(3),
        condition_number=3.0,
        residuals_mm=np.full(4, 0.02),
        residual_rms_mm=0.02,
        expected_flange_error_mm=0.04,
        compliance=compliance,
        warnings=["kept"],
    )


IN_FORCE = robot_in_force()


def warmed(
    robot: RobotCalibration,
    zeros: FloatArray = ZEROS,
    growth: float = GROWTH,
    offset: FloatArray = OFFSET,
) -> RobotCalibration:
    """The truth: ``robot`` warmed, its sensor's readings moved by ``offset``."""
    T_fs = robot.T_flange_sensor.copy()
    T_fs[:3, 3] -= T_fs[:3, :3] @ offset
    return replace(robot, chain=drifted_chain(robot.chain, zeros, growth), T_flange_sensor=T_fs)


def scans_at(
    truth: RobotCalibration,
    joints_deg: FloatArray,
    spheres: list[str],
    centres: dict[str, FloatArray] | None = None,
) -> list[RobotScan]:
    """Noise-free scans: each sphere centre (``centres``, else the truth's) in the sensor
    frame of the truth at ``joints_deg`` (N, 6)."""
    known = centres or truth.sphere_centres_base_mm
    Q = np.asarray(joints_deg, dtype=float)
    T = truth.flange_poses_from_joints(Q) @ truth.T_flange_sensor
    return [
        RobotScan(name, q, (invert(T_k) @ np.append(known[name], 1.0))[:3])
        for q, name, T_k in zip(Q, spheres, T, strict=True)
    ]


def scans_of(
    truth: RobotCalibration, plan: DriftPlan, centres: dict[str, FloatArray] | None = None
) -> list[RobotScan]:
    """:func:`scans_at` the plan's joints."""
    return scans_at(truth, plan.joints_deg, plan.spheres, centres)


def truth_robot(cell: Any) -> RobotCalibration:
    """A simulated cell's true arm (its transmission error too), hand-eye and spheres as a
    robot model (day 0)."""
    from backend.engine.robot_calibration import MASS_POINTS

    t = cell.truth
    mask = np.zeros((6, 3), dtype=bool)
    for k, (_, carried_by) in enumerate(MASS_POINTS):
        mask[:carried_by, k] = True
    compliance = np.outer(t.robot.compliance_rad_per_nm, t.robot.masses_kg) * 1e6 * mask
    nominal = chain_from_config(cell.station.robot)
    return RobotCalibration(
        nominal=nominal,
        chain=t.robot.rigid(),
        T_flange_sensor=t.T_flange_flex,
        sphere_centres_base_mm=dict(t.sphere_centres_base_mm),
        kept=[],
        dropped=[],
        singular_values=np.ones(1),
        condition_number=1.0,
        residuals_mm=np.zeros(1),
        residual_rms_mm=0.0,
        expected_flange_error_mm=0.0,
        compliance=compliance,
        transmission_deg=np.array(t.robot.transmission_deg, dtype=float),
    )


def commission_robot(session: Any, station: str, robot: RobotCalibration) -> int:
    """``robot`` in force as a robot session's solve leaves it (a ``kind="robot"``
    calibration of the flexible sensor and its identified robot model); the model's id."""
    from backend.services import calibrations
    from backend.services import robot_models as rm
    from backend.services.stations import get_sensor, get_station

    row = get_station(session, station)
    config = station_from_dict(row.config)
    made = calibrations.record_calibration(
        session,
        get_sensor(session, row.id, config.flexible_sensor.name),
        robot.T_flange_sensor.tolist(),
        inputs={},
        result={"robot": robot.as_json()},
        residuals=[],
        residual_rms=None,
        warnings=[],
        who="commissioning",
        kind="robot",
    )
    model = rm.record_robot_model(
        session, row.id, robot, source="identified", who="commissioning", calibration_id=made.id
    )
    calibrations.activate(session, made.id, "commissioning", "day 0")
    return model.id
