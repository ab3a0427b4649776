"""Calibrations: immutable records of solves, activation, rollback, history and difference.

A calibration gives its sensor one pose: ``T_flange_sensor`` for the flexible sensor (the
hand-eye, paper section 3.1, Eq. 9-14), ``T_base_sensor`` for a stationary one (section
3.2, Eq. 23). Activation only moves the sensor's pointer in ``active_calibrations`` and
writes an audit event; the calibration rows themselves are never changed.

A *robot* calibration (``kind="robot"``, beyond the paper) is a calibration of the
flexible sensor too: its ``T`` is the ``T_flange_sensor`` identified jointly with the
robot's kinematic errors, and ``result["robot"]`` holds the whole
:class:`~backend.engine.robot_calibration.RobotCalibration` (:func:`robot_calibration_of`),
which its solve also records as a robot model (``backend/services/robot_models.py``, the
robot layer). Activating a robot calibration puts both in force in one step: the hand-eye
on the flexible sensor, its robot model on the robot layer; rollback is per layer.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload

from backend.engine.frames import (
    as_nested_list,
    invert,
    parse_pose,
    rotation_angle_deg,
)
from backend.engine.robot_calibration import RobotCalibration
from backend.services import robot_models
from backend.services.errors import ConflictError, InvalidError
from backend.services.robot_models import flange_difference, scan_joints
from backend.services.rows import get_row
from db.models import ActivationEvent, ActiveCalibration, Calibration, Sensor

#: Which pose a calibration of each kind gives.
POSE_OF_KIND = {
    "flexible": "T_flange_sensor",
    "stationary": "T_base_sensor",
    "robot": "T_flange_sensor",
}
#: The calibration kinds each sensor kind takes (its own kind first, the default).
KINDS_OF_SENSOR = {"flexible": ("flexible", "robot"), "stationary": ("stationary",)}


def record_calibration(
    session: Session,
    sensor: Sensor,
    T: Any,
    *,
    inputs: Mapping[str, Any],
    result: Mapping[str, Any],
    residuals: Any,
    residual_rms: float | None,
    warnings: Sequence[str],
    who: str,
    session_id: int | None = None,
    kind: str | None = None,
) -> Calibration:
    """Store one solve's outcome for ``sensor`` (not active until :func:`activate`).

    ``kind`` defaults to the sensor's kind; the flexible sensor also takes ``"robot"``.
    """
    kind = kind or sensor.kind
    if kind not in KINDS_OF_SENSOR[sensor.kind]:
        raise InvalidError(f"a {sensor.kind} sensor takes no {kind} calibration", "kind")
    pose = parse_pose(T, POSE_OF_KIND[kind])
    calibration = Calibration(
        station_id=sensor.station_id,
        sensor_id=sensor.id,
        session_id=session_id,
        kind=kind,
        T=as_nested_list(pose),
        inputs=dict(inputs),
        result=dict(result),
        residuals=residuals,
        residual_rms=residual_rms,
        warnings=list(warnings),
        created_by=who,
    )
    session.add(calibration)
    session.flush()
    return calibration


def get_calibration(session: Session, calibration_id: int) -> Calibration:
    return get_row(session, Calibration, calibration_id, "calibration", "calibration_id")


def robot_calibration_of(calibration: Calibration) -> RobotCalibration | None:
    """The robot calibration a calibration carries (``kind="robot"``), else ``None``."""
    if calibration.kind != "robot":
        return None
    return RobotCalibration.from_json(calibration.result["robot"])


def active_calibration_id(session: Session, sensor_id: int) -> int | None:
    return session.scalar(
        select(ActiveCalibration.calibration_id).where(ActiveCalibration.sensor_id == sensor_id)
    )


def _set_active(
    session: Session, calibration: Calibration, action: str, who: str, why: str
) -> ActivationEvent:
    if not why.strip():
        raise InvalidError("say why the calibration is put in force", "why")
    row = session.get(ActiveCalibration, calibration.sensor_id)
    previous = row.calibration_id if row is not None else None
    if previous == calibration.id:
        raise ConflictError(f"calibration {calibration.id} is already active", "calibration_id")
    if row is None:
        session.add(
            ActiveCalibration(sensor_id=calibration.sensor_id, calibration_id=calibration.id)
        )
    else:
        row.calibration_id = calibration.id
    event = ActivationEvent(
        station_id=calibration.station_id,
        subject="calibration",
        action=action,
        sensor_id=calibration.sensor_id,
        activated_id=calibration.id,
        previous_id=previous,
        who=who,
        why=why,
    )
    session.add(event)
    session.flush()
    return event


def activate(session: Session, calibration_id: int, who: str, why: str) -> ActivationEvent:
    """Put a calibration in force for its sensor (audited).

    A robot calibration also puts its robot model in force (a second event, of the robot
    layer, with the same who and why) unless that model already is.
    """
    calibration = get_calibration(session, calibration_id)
    event = _set_active(session, calibration, "activate", who, why)
    model = robot_models.identified_model_of(session, calibration.id)
    in_force = robot_models.robot_model_id_in_force(session, calibration.station_id)
    if model is not None and model.id != in_force:
        robot_models.activate_robot_model(session, model.id, who, why)
    return event


def rollback(session: Session, sensor: Sensor, who: str, why: str) -> ActivationEvent:
    """Put back the calibration that was in force before the current one was activated.

    Rollbacks stack: each goes one activation further back, following the ``activate``
    events (a rollback's own event is not a step to return to).
    """
    current = active_calibration_id(session, sensor.id)
    if current is None:
        raise ConflictError(f"sensor {sensor.name!r} has no active calibration", "sensor")
    activated = session.scalar(
        select(ActivationEvent)
        .where(
            ActivationEvent.subject == "calibration",
            ActivationEvent.sensor_id == sensor.id,
            ActivationEvent.action == "activate",
            ActivationEvent.activated_id == current,
        )
        .order_by(ActivationEvent.id.desc())
        .limit(1)
    )
    if activated is None or activated.previous_id is None:
        raise ConflictError(
            f"sensor {sensor.name!r} has no earlier calibration to roll back to", "sensor"
        )
    return _set_active(
        session, get_calibration(session, activated.previous_id), "rollback", who, why
    )


def history(
    session: Session, sensor: Sensor, *, with_inputs: bool = False
) -> tuple[list[Calibration], list[ActivationEvent]]:
    """Every calibration of ``sensor`` and every activation event, oldest first.

    ``with_inputs``: the calibrations' inputs loaded too, in one more query (else each is
    read when first asked for; the dashboards never ask)."""
    query = select(Calibration).where(Calibration.sensor_id == sensor.id)
    if with_inputs:
        query = query.options(selectinload(Calibration.inputs_row))
    calibrations = session.scalars(query.order_by(Calibration.id))
    events = session.scalars(
        select(ActivationEvent)
        .where(ActivationEvent.subject == "calibration", ActivationEvent.sensor_id == sensor.id)
        .order_by(ActivationEvent.id)
    )
    return list(calibrations), list(events)


@dataclass(frozen=True)
class CalibrationDifference:
    """How far calibration ``b`` moves its sensor from calibration ``a``.

    ``T_a_b = T_a^-1 T_b`` is the pose of the sensor frame of ``b`` in the sensor frame of
    ``a``; ``translation_mm`` is ``t_b - t_a`` in the parent frame (flange or base). When
    either is a robot calibration, ``flange`` says how far the flange positions of the two
    robot models differ over the poses of the robot scans (:func:`flange_difference`).
    """

    a: int
    b: int
    pose: str
    translation_mm: tuple[float, float, float]
    translation_norm_mm: float
    rotation_deg: float
    T_a_b: list[list[float]]
    flange: dict[str, Any] | None = None


def difference(session: Session, a_id: int, b_id: int) -> CalibrationDifference:
    """The difference of two calibrations of the same sensor, mm and degrees."""
    a, b = get_calibration(session, a_id), get_calibration(session, b_id)
    if a.sensor_id != b.sensor_id:
        raise InvalidError("the two calibrations are of different sensors", "b")
    T_a, T_b = np.asarray(a.T, dtype=float), np.asarray(b.T, dtype=float)
    dt = T_b[:3, 3] - T_a[:3, 3]
    T_a_b = invert(T_a) @ T_b
    flange = None
    robot_a, robot_b = robot_calibration_of(a), robot_calibration_of(b)
    if robot_a is not None or robot_b is not None:
        # Over the poses b's robot scans were taken at (else a's).
        joints = scan_joints(b) if robot_b is not None else None
        joints = joints if joints is not None else scan_joints(a)
        if joints is not None:
            flange = flange_difference(robot_a, robot_b, joints)
    return CalibrationDifference(
        a=a.id,
        b=b.id,
        pose=POSE_OF_KIND[a.kind],
        translation_mm=(float(dt[0]), float(dt[1]), float(dt[2])),
        translation_norm_mm=float(np.linalg.norm(dt)),
        rotation_deg=rotation_angle_deg(T_a_b[:3, :3]),
        T_a_b=as_nested_list(T_a_b),
        flange=flange,
    )
