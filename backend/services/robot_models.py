"""The robot layer of the station's calibration state: which robot model is in force.

Beyond the paper (``docs/robot_calibration.md``): the station's accuracy lives in two
layers. The *robot model* belongs to the robot: a
:class:`~backend.engine.robot_calibration.RobotCalibration` identified from sphere scans
(source ``"identified"``, made by a robot session's solve together with the flexible
sensor's ``kind="robot"`` calibration) or a drift check's update of one (source
``"drift"``). The *hand-eye* ``T_flange_sensor`` belongs to the flexible sensor
(``backend/services/calibrations.py``). Where the flange really is at a reported pose is
the robot model's rule :meth:`~backend.engine.robot_calibration.RobotCalibration.T_base_flange_at`;
with no model in force the controller's own kinematics (the *nominal robot*) stand.

Robot models are write-once rows (``robot_models``); the one in force is the station's
pointer ``active_robot_models`` (no row: the nominal robot). Every change of the pointer
is an audited :class:`~db.models.ActivationEvent` of subject ``"robot"``: ``activate``,
``rollback`` (one activation further back, stacking as calibrations' rollbacks do, on
this layer only) and ``nominal`` (back to the nominal robot, ``activated_id`` ``None``),
which is refused unless the caller confirms the flange error it costs
(:func:`nominal_preview`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.engine.frames import FloatArray
from backend.engine.robot_calibration import RobotCalibration, random_work_joints
from backend.services.errors import ConflictError, InvalidError
from backend.services.rows import get_row
from db.models import (
    ActivationEvent,
    ActiveCalibration,
    ActiveRobotModel,
    Calibration,
    RobotModel,
    Sensor,
)

SOURCES = ("identified", "drift")
#: Work poses the nominal preview takes when the robot model has no robot scans.
PREVIEW_POSES = 200
#: How close (mm) ``confirm_loss_mm`` must state the preview's median flange difference:
#: the value to 0.001 mm.
CONFIRM_TOLERANCE_MM = 0.0005


def record_robot_model(
    session: Session,
    station_id: int,
    robot: RobotCalibration,
    *,
    source: str,
    who: str,
    calibration_id: int | None = None,
    parent_id: int | None = None,
    drift_check_id: int | None = None,
    note: str = "",
) -> RobotModel:
    """Store a robot model of station ``station_id`` (not in force until activated).

    A ``drift`` update of ``parent_id`` without ``calibration_id`` takes its parent's (the
    robot calibration whose scans the nominal preview is evaluated over).
    """
    if source not in SOURCES:
        raise InvalidError(f"source is one of {SOURCES}", "source")
    if parent_id is not None:
        parent = get_robot_model(session, parent_id, "parent_id")
        if parent.station_id != station_id:
            raise InvalidError(f"robot model {parent_id} is of another station", "parent_id")
        if source == "drift" and calibration_id is None:
            calibration_id = parent.calibration_id
    row = RobotModel(
        station_id=station_id,
        source=source,
        calibration_id=calibration_id,
        parent_id=parent_id,
        drift_check_id=drift_check_id,
        model=robot.as_json(),
        note=note,
        created_by=who,
    )
    session.add(row)
    session.flush()
    return row


def get_robot_model(
    session: Session, robot_model_id: int, field: str = "robot_model_id"
) -> RobotModel:
    return get_row(session, RobotModel, robot_model_id, "robot model", field)


def robot_of(row: RobotModel) -> RobotCalibration:
    """The robot calibration a robot model row keeps."""
    return RobotCalibration.from_json(row.model)


def robot_model_id_in_force(session: Session, station_id: int) -> int | None:
    """The id of the robot model in force (``None``: the nominal robot)."""
    return session.scalar(
        select(ActiveRobotModel.robot_model_id).where(ActiveRobotModel.station_id == station_id)
    )


def robot_model_in_force(
    session: Session, station_id: int
) -> tuple[RobotModel | None, RobotCalibration | None]:
    """The robot model in force and its parsed calibration; ``(None, None)``: nominal."""
    model_id = robot_model_id_in_force(session, station_id)
    if model_id is None:
        return None, None
    row = get_robot_model(session, model_id)
    return row, robot_of(row)


def identified_model_of(session: Session, calibration_id: int) -> RobotModel | None:
    """The robot model a ``kind="robot"`` calibration identified (``None`` for others)."""
    return session.scalar(
        select(RobotModel)
        .where(RobotModel.calibration_id == calibration_id, RobotModel.source == "identified")
        .order_by(RobotModel.id)
        .limit(1)
    )


def _set_in_force(
    session: Session,
    station_id: int,
    robot_model_id: int | None,
    action: str,
    who: str,
    why: str,
) -> ActivationEvent:
    if not why.strip():
        raise InvalidError("say why the robot model is changed", "why")
    row = session.get(ActiveRobotModel, station_id)
    previous = row.robot_model_id if row is not None else None
    if previous == robot_model_id:
        if robot_model_id is None:
            raise ConflictError("the nominal robot is already in force", "station")
        raise ConflictError(f"robot model {robot_model_id} is already in force", "robot_model_id")
    if robot_model_id is None:
        assert row is not None
        session.delete(row)
    elif row is None:
        session.add(ActiveRobotModel(station_id=station_id, robot_model_id=robot_model_id))
    else:
        row.robot_model_id = robot_model_id
    event = ActivationEvent(
        station_id=station_id,
        subject="robot",
        action=action,
        sensor_id=None,
        activated_id=robot_model_id,
        previous_id=previous,
        who=who,
        why=why,
    )
    session.add(event)
    session.flush()
    return event


def activate_robot_model(
    session: Session, robot_model_id: int, who: str, why: str
) -> ActivationEvent:
    """Put a robot model in force for its station (audited)."""
    model = get_robot_model(session, robot_model_id)
    return _set_in_force(session, model.station_id, model.id, "activate", who, why)


def rollback_robot_model(session: Session, station_id: int, who: str, why: str) -> ActivationEvent:
    """Put back the robot model in force before the current one (or before the nominal
    robot was put back), on this layer only.

    Rollbacks stack: each follows the ``activate`` (or ``nominal``) event that put the
    current state in force to the model before it. A rollback that would land on the
    nominal robot is refused: that is :func:`back_to_nominal`, whose confirmation states
    the loss.
    """
    current = robot_model_id_in_force(session, station_id)
    query = select(ActivationEvent).where(
        ActivationEvent.subject == "robot", ActivationEvent.station_id == station_id
    )
    if current is None:
        query = query.where(ActivationEvent.action == "nominal")
    else:
        query = query.where(
            ActivationEvent.action == "activate", ActivationEvent.activated_id == current
        )
    event = session.scalar(query.order_by(ActivationEvent.id.desc()).limit(1))
    if event is None or event.previous_id is None:
        if current is None:
            raise ConflictError("no robot model was in force before the nominal robot", "station")
        raise ConflictError(
            f"no robot model was in force before robot model {current}: going back to the "
            "nominal robot is its own action (back to nominal), with its predicted loss",
            "station",
        )
    return _set_in_force(session, station_id, event.previous_id, "rollback", who, why)


def scan_joints(calibration: Calibration | None) -> FloatArray | None:
    """The joint angles (N, 6), deg, of a robot calibration's scans (``None``: none)."""
    if calibration is None:
        return None
    scans = calibration.inputs.get("scans") or []
    joints = [s["joints_deg"] for s in scans if isinstance(s, dict) and "joints_deg" in s]
    return np.asarray(joints, dtype=float).reshape(-1, 6) if joints else None


def flange_difference(
    a: RobotCalibration | None, b: RobotCalibration | None, joints_deg: FloatArray
) -> dict[str, Any]:
    """How far the flange positions of two robot models differ over ``joints_deg`` (N, 6).

    ``a`` or ``b`` ``None`` stands for the nominal model (the controller's own
    kinematics); a robot model's flange is its calibrated chain with its gravity
    deflection; mm, over each joint set.
    """
    robot = a if a is not None else b
    assert robot is not None

    def positions(model: RobotCalibration | None) -> FloatArray:
        poses = (
            robot.nominal.flange_poses(joints_deg)
            if model is None
            else model.flange_poses_from_joints(joints_deg)
        )
        return np.asarray(poses[:, :3, 3])

    d = np.linalg.norm(positions(b) - positions(a), axis=1)
    return {
        "poses": len(d),
        "median_mm": float(np.median(d)),
        "rms_mm": float(np.sqrt(np.mean(d**2))),
        "max_mm": float(np.max(d)),
    }


def _stats(d: FloatArray) -> dict[str, float]:
    return {
        "median": float(np.median(d)),
        "rms": float(np.sqrt(np.mean(d**2))),
        "max": float(np.max(d)),
    }


def _hand_eye_in_force(session: Session, station_id: int) -> Calibration | None:
    return session.scalar(
        select(Calibration)
        .join(ActiveCalibration, ActiveCalibration.calibration_id == Calibration.id)
        .join(Sensor, Sensor.id == ActiveCalibration.sensor_id)
        .where(Sensor.station_id == station_id, Sensor.kind == "flexible")
    )


def nominal_preview(session: Session, station_id: int) -> dict[str, Any]:
    """The predicted loss of going back to the nominal robot.

    Over the joints of the robot scans the model in force was identified from (else
    :data:`PREVIEW_POSES` random work poses): ``flange_difference_mm``, how far the
    nominal flange positions lie from the model's (median, rms, max, mm), the flange error
    to expect after the change (the model's own predicted error before:
    ``flange_error_mm.before``, ``.after`` = the median difference); and, with the
    hand-eye in force and the scans' sphere centres (sensor frame), ``point_difference_mm``:
    how far the sensor's measured points move at its working point if the hand-eye is kept
    (a hand-eye solved again through the nominal robot absorbs part of it).
    """
    row, robot = robot_model_in_force(session, station_id)
    if row is None or robot is None:
        raise ConflictError("the nominal robot is already in force", "station")
    calibration = session.get(Calibration, row.calibration_id) if row.calibration_id else None
    joints = scan_joints(calibration)
    poses_from = "robot scans"
    if joints is None:
        joints = random_work_joints(robot.nominal, PREVIEW_POSES, seed=0)
        poses_from = "random work poses"
    flange = flange_difference(robot, None, joints)
    preview: dict[str, Any] = {
        "robot_model_id": row.id,
        "poses": flange["poses"],
        "poses_from": poses_from,
        "flange_difference_mm": {k: flange[f"{k}_mm"] for k in ("median", "rms", "max")},
        "flange_error_mm": {
            "before": float(robot.expected_flange_error_mm),
            "after": flange["median_mm"],
        },
        "point_difference_mm": None,
        "hand_eye_calibration_id": None,
    }
    hand_eye = _hand_eye_in_force(session, station_id)
    centres = _scan_centres(calibration)
    if hand_eye is not None and centres is not None and len(centres) == len(joints):
        T_fs = np.asarray(hand_eye.T, dtype=float)
        T_model = robot.flange_poses_from_joints(joints)
        T_nominal = robot.nominal.flange_poses(joints)
        c = np.c_[centres, np.ones(len(centres))]
        p_model = np.einsum("nij,jk,nk->ni", T_model, T_fs, c)[:, :3]
        p_nominal = np.einsum("nij,jk,nk->ni", T_nominal, T_fs, c)[:, :3]
        preview["point_difference_mm"] = _stats(np.linalg.norm(p_nominal - p_model, axis=1))
        preview["hand_eye_calibration_id"] = hand_eye.id
    return preview


def _scan_centres(calibration: Calibration | None) -> FloatArray | None:
    if calibration is None:
        return None
    scans = calibration.inputs.get("scans") or []
    centres = [s["centre_sensor_mm"] for s in scans if "centre_sensor_mm" in s]
    return np.asarray(centres, dtype=float).reshape(-1, 3) if centres else None


def back_to_nominal(
    session: Session, station_id: int, who: str, why: str, confirm_loss_mm: float
) -> ActivationEvent:
    """Put the nominal robot back in force (audited, action ``"nominal"``).

    ``confirm_loss_mm`` must state the predicted loss: the median flange difference of
    :func:`nominal_preview` to 0.001 mm; anything else is refused on that field.
    """
    preview = nominal_preview(session, station_id)
    loss = preview["flange_difference_mm"]["median"]
    if not np.isfinite(confirm_loss_mm) or abs(confirm_loss_mm - loss) > CONFIRM_TOLERANCE_MM:
        raise InvalidError(
            f"going back to the nominal robot moves the flange by {loss:.3f} mm (median over "
            f"{preview['poses']} {preview['poses_from']}); confirm that loss as "
            f"confirm_loss_mm = {loss:.3f}",
            "confirm_loss_mm",
        )
    return _set_in_force(session, station_id, None, "nominal", who, why)


def robot_models_of(session: Session, station_id: int) -> list[RobotModel]:
    """Every robot model of the station, oldest first."""
    return list(
        session.scalars(
            select(RobotModel).where(RobotModel.station_id == station_id).order_by(RobotModel.id)
        )
    )


def history(session: Session, station_id: int) -> tuple[list[RobotModel], list[ActivationEvent]]:
    """Every robot model of the station and every event of the robot layer, oldest first."""
    events = session.scalars(
        select(ActivationEvent)
        .where(ActivationEvent.subject == "robot", ActivationEvent.station_id == station_id)
        .order_by(ActivationEvent.id)
    )
    return robot_models_of(session, station_id), list(events)


def summary(row: RobotModel, in_force: int | None = None) -> dict[str, Any]:
    """A robot model as the API lists it (without the whole model)."""
    model = row.model
    return {
        "id": row.id,
        "source": row.source,
        "calibration_id": row.calibration_id,
        "parent_id": row.parent_id,
        "drift_check_id": row.drift_check_id,
        "note": row.note,
        "created_by": row.created_by,
        "created_at": row.created_at,
        "in_force": row.id == in_force,
        "expected_flange_error_mm": float(model.get("expected_flange_error_mm", 0.0)),
        "expected_point_error_mm": float(model.get("expected_point_error_mm", 0.0)),
        "residual_rms_mm": float(model.get("residual_rms_mm", 0.0)),
    }


def solved_through(session: Session, calibration: Calibration) -> int | None:
    """The robot model a flexible sensor's hand-eye was solved through (``None``: the
    nominal robot): a robot calibration's own model, else what its inputs recorded."""
    if calibration.kind == "robot":
        model = identified_model_of(session, calibration.id)
        return model.id if model is not None else None
    value = calibration.inputs.get("robot_model_id")
    return int(value) if value is not None else None


def gauge_warnings(session: Session, station_id: int) -> list[str]:
    """A warning if the hand-eye in force was solved through another robot model than the
    one in force (the two then measure with different gauges)."""
    hand_eye = _hand_eye_in_force(session, station_id)
    if hand_eye is None:
        return []
    through = solved_through(session, hand_eye)
    in_force = robot_model_id_in_force(session, station_id)
    if through == in_force:
        return []
    return [
        f"the flexible sensor's hand-eye (calibration {hand_eye.id}) was solved through "
        f"{_name(through)}, but {_name(in_force)} is in force: solve the hand-eye again "
        "or put its robot model back"
    ]


def _name(robot_model_id: int | None) -> str:
    return "the nominal robot" if robot_model_id is None else f"robot model {robot_model_id}"
