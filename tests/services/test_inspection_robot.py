"""Ingest with a robot model in force (issues 9, 15): the flexible readings' flange poses
are the calibrated chain's, from the reading's joints or from the nominal inverse
kinematics of the reported pose; the robot layer back to nominal, they are the reported.

The robot's known error here is a 1 mm shift of its whole chain along base x (the base
frame is off): the flange really is ``T_shift @ T_reported`` at any joints, on either
wrist branch, so every flexible point unifies 1 mm further along base x than the nominal
robot says, and the stationary points do not move.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.engine.frames import (
    invert,
    transform_from_rt,
    transform_from_xyzabc,
    transform_points,
)
from backend.engine.kinematics import chain_from_config
from backend.engine.robot_calibration import RobotCalibration
from backend.services import calibrations, inspection, robot_models
from backend.services.errors import InvalidError
from backend.services.stations import (
    get_sensor,
    get_station,
    import_station,
    spec_from_config,
)
from backend.station.config import load_station
from db.models import Product
from tests.utils.seed import put_all_in_force
from tests.utils.synthetic import known_robot

SHIFT_MM = np.array([1.0, 0.0, 0.0])


def _robot_calibration(config: Any, T_flange_sensor: np.ndarray) -> RobotCalibration:
    nominal = chain_from_config(config.robot)
    T_parent_joint = nominal.T_parent_joint.copy()
    T_parent_joint[0] = transform_from_rt(np.eye(3), SHIFT_MM) @ T_parent_joint[0]
    chain = replace(nominal, T_parent_joint=T_parent_joint)
    return known_robot(nominal, chain, T_flange_sensor, kept=["base x"])


def _seed(session: Session) -> tuple[Any, dict[str, np.ndarray], list[dict[str, Any]]]:
    """The paper cell at its design poses; one product at nominal, with its joints."""
    config = load_station()
    station = import_station(session, spec_from_config(config))
    poses = {s.name: s.design_pose() for s in config.sensors}
    put_all_in_force(session, station.id, lambda name: poses[name], who="t", reason="design")
    chain = chain_from_config(config.robot)
    T_base_work = transform_from_xyzabc(config.panel.design_T_base_work_xyzabc)
    flexible = config.flexible_sensor.name
    home = np.asarray(config.robot.home_deg, dtype=float)
    readings = []
    for point in config.points:
        p_base = transform_points(T_base_work, np.asarray(point.nominal_work_mm))
        if point.sensor == flexible:
            assert point.taught_pose_xyzabc is not None
            taught = transform_from_xyzabc(point.taught_pose_xyzabc)
            q = chain.inverse(taught, home)
            T_reported = chain.flange_pose(q)  # the nominal robot's pose at those joints
            p = transform_points(invert(T_reported @ poses[flexible]), p_base)
            readings.append(
                {"point": point.name, "p": p, "T": T_reported.tolist(), "q": tuple(q.tolist())}
            )
        else:
            p = transform_points(invert(poses[point.sensor]), p_base)
            readings.append({"point": point.name, "p": p, "T": None, "q": None})
    return config, poses, readings


def _ingest(
    session: Session, serial: str, readings: list[dict[str, Any]], joints: bool
) -> dict[str, Any]:
    answer = inspection.ingest_product(
        session,
        load_station().name,
        serial,
        1,
        None,
        [
            inspection.Reading(r["point"], tuple(r["p"]), r["T"], None, r["q"] if joints else None)
            for r in readings
        ],
        {},
    )
    return answer.body


@pytest.mark.parametrize("joints", [True, False], ids=["joints given", "nominal IK"])
def test_a_robot_calibration_moves_the_flexible_points_by_its_known_error(
    session: Session, joints: bool
) -> None:
    config, poses, readings = _seed(session)
    flexible = config.flexible_sensor.name
    before = _ingest(session, "R0", readings, joints)
    robot = _robot_calibration(config, poses[flexible])
    station_id = get_station(session, config.name).id
    made = calibrations.record_calibration(
        session, get_sensor(session, station_id, flexible), poses[flexible].tolist(),
        inputs={}, result={"robot": robot.as_json()}, residuals=[], residual_rms=None,
        warnings=[], who="t", kind="robot",
    )  # fmt: skip
    model = robot_models.record_robot_model(
        session, station_id, robot, source="identified", who="t", calibration_id=made.id
    )
    calibrations.activate(session, made.id, "t", "robot calibrated")
    after = _ingest(session, "R1", readings, joints)
    assert after["calibration_ids"][flexible] == made.id
    assert before["robot_model_id"] is None and after["robot_model_id"] == model.id
    R_work_base = np.array(after["T_work_base"])[:3, :3]
    expected = R_work_base @ SHIFT_MM  # the locating points are stationary: same frame
    assert np.array(after["T_work_base"]) == pytest.approx(np.array(before["T_work_base"]))
    sensor_of = {p.name: p.sensor for p in config.points}
    moved = 0
    for p, q in zip(before["points"], after["points"], strict=True):
        change = np.array(q["work_mm"]) - np.array(p["work_mm"])
        if sensor_of[p["point"]] == flexible:
            assert change == pytest.approx(expected, abs=1e-6), p["point"]
            moved += 1
        else:
            assert change == pytest.approx(np.zeros(3), abs=1e-9), p["point"]
    assert moved > 0
    # The parsed robot calibration is cached with the pose: the next product is the same.
    again = _ingest(session, "R2", readings, joints)
    assert np.array([p["work_mm"] for p in again["points"]]) == pytest.approx(
        np.array([p["work_mm"] for p in after["points"]]), abs=1e-12
    )
    # The robot layer alone back to nominal: the next product reads as before, with the
    # robot calibration's hand-eye still in force (the cache follows the robot layer).
    loss = robot_models.nominal_preview(session, station_id)["flange_difference_mm"]["median"]
    assert loss == pytest.approx(1.0, abs=1e-9)  # the known shift, at any pose
    robot_models.back_to_nominal(session, station_id, "t", "robot replaced", loss)
    nominal = _ingest(session, "R3", readings, joints)
    assert nominal["calibration_ids"][flexible] == made.id and nominal["robot_model_id"] is None
    assert np.array([p["work_mm"] for p in nominal["points"]]) == pytest.approx(
        np.array([p["work_mm"] for p in before["points"]]), abs=1e-9
    )
    stored = session.scalars(select(Product).order_by(Product.id)).all()
    assert [p.robot_model_id for p in stored] == [None, model.id, model.id, None]


def test_joints_on_a_stationary_reading_are_refused(session: Session) -> None:
    _, _, readings = _seed(session)
    k = next(k for k, r in enumerate(readings) if r["q"] is None)
    readings[k] = {**readings[k], "q": (0.0,) * 6}
    with pytest.raises(InvalidError) as refused:
        _ingest(session, "X", readings, joints=True)
    assert refused.value.field == f"readings[{k}].joints_deg"
