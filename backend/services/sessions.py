"""Calibration sessions: the technician's guided runs that end in calibrations.

A ``flexible`` session collects sphere scans (the flange pose with a stripe profile or a
measured centre, and the joints where the controller reports them) and solves the
hand-eye ``T_flange_sensor`` (paper section 3.1, Eq. 9-14) through the robot model in
force (``backend/services/robot_models.py``): the flange poses it solves with are the
model's corrected ones; a ``stationary`` session collects target captures, one or more
per stationary sensor (flange pose, the flexible camera's and the stationary camera's
view of the two target faces as images or hole centres) and solves each
``T_base_sensor`` (section 3.2, Eq. 23) with the flexible sensor's active hand-eye and
the robot model in force. Each records the robot model it went through
(``robot_model_id``, ``None`` for the nominal robot). Both solves go through the solver
contract (:func:`backend.engine.contract.solve`), so the stored inputs are exactly what a
``hvi solve`` run would take. A solve makes new, inactive calibrations; the session and
its inputs are kept for review.

A ``robot`` session (beyond the paper, ``docs/robot_calibration.md``) calibrates the
robot itself jointly with the hand-eye: it takes a scan plan (:func:`plan_robot_scans`, the engine's
:func:`~backend.engine.robot_scan_plan.plan_scans`: joint sets over both standard
spheres, with the condition number and the flange accuracy to expect), robot scans
(joint angles, sphere, and the sphere centre in the sensor frame or the stripe it is
fitted from), and solves with the certified distance of the two sphere centres
(:func:`~backend.engine.robot_calibration.identify_robot`): a calibration of the flexible
sensor of kind ``"robot"``, and its robot model (source ``"identified"``); activating
the calibration puts both in force.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session, selectinload

from backend.engine.contract import solve
from backend.engine.errors import InputError
from backend.engine.frames import FloatArray, as_nested_list, parse_pose
from backend.engine.kinematics import SerialChain, chain_from_config
from backend.engine.robot_calibration import RobotCalibration, RobotScan, identify_robot
from backend.engine.robot_scan_plan import plan_scans
from backend.engine.sphere_fit import sphere_centre_from_profile
from backend.services import calibrations, robot_models
from backend.services.errors import ConflictError, InvalidError
from backend.services.robot_scans import check_joint_limits, scanned_sphere
from backend.services.rows import get_row
from backend.services.stations import get_sensor, get_station, sensors_of
from backend.station.captures import ROBOT_SCANS
from backend.station.config import FACE_TOWARD_CAMERA, StationConfig, station_from_dict
from db.models import (
    Calibration,
    CalibrationSession,
    RobotModel,
    Sensor,
    SessionInput,
    Station,
)

KINDS = ("flexible", "stationary", "robot")
#: The inputs each kind of session takes.
INPUTS_OF_KIND = {
    "flexible": ("sphere_scan",),
    "stationary": ("target_capture",),
    "robot": ("robot_plan", "robot_scan"),
}
#: Scans a robot scan plan may ask for.
MIN_PLAN_SCANS, MAX_PLAN_SCANS = 12, 200


def create_session(
    session: Session, station_name: str, kind: str, params: Mapping[str, Any], who: str
) -> CalibrationSession:
    """A new session of ``kind`` with solver parameters (``method``, sphere radius, ...)."""
    if kind not in KINDS:
        raise InvalidError(f"kind is one of {KINDS}", "kind")
    station = get_station(session, station_name)
    row = CalibrationSession(station_id=station.id, kind=kind, params=dict(params), created_by=who)
    session.add(row)
    session.flush()
    return row


def get_session(session: Session, session_id: int) -> CalibrationSession:
    return get_row(session, CalibrationSession, session_id, "calibration session", "session_id")


def add_input(
    session: Session, session_id: int, kind: str, body: Mapping[str, Any], sensor: str | None
) -> SessionInput:
    """Add a sphere scan or a target capture (``sensor``: the stationary sensor it is for)."""
    run = get_session(session, session_id)
    if kind not in INPUTS_OF_KIND[run.kind]:
        takes = " and ".join(f"{k}s" for k in INPUTS_OF_KIND[run.kind])
        raise ConflictError(f"a {run.kind} session takes {takes}", "kind")
    sensor_id = None
    if sensor is not None:
        row = get_sensor(session, run.station_id, sensor)
        if row.kind != "stationary":
            raise InvalidError("target captures calibrate stationary sensors", "sensor")
        sensor_id = row.id
    item = SessionInput(session_id=run.id, kind=kind, sensor_id=sensor_id, body=dict(body))
    session.add(item)
    session.flush()
    return item


def add_target_captures(
    session: Session, session_id: int, captures: Sequence[Mapping[str, Any]]
) -> list[SessionInput]:
    """Add target captures in order, each a capture's body with the ``sensor`` it is for
    (as the cell's target drafts give them)."""
    return [
        add_input(
            session,
            session_id,
            "target_capture",
            {k: v for k, v in capture.items() if k != "sensor"},
            capture["sensor"],
        )
        for capture in captures
    ]


def inputs_of(session: Session, session_id: int, kind: str | None = None) -> list[SessionInput]:
    """A session's inputs in the order added (only those of ``kind`` if given)."""
    query = select(SessionInput).where(SessionInput.session_id == session_id)
    if kind is not None:
        query = query.where(SessionInput.kind == kind)
    return list(session.scalars(query.order_by(SessionInput.id)))


def calibrations_of(
    session: Session, session_id: int, *, with_inputs: bool = False
) -> list[Calibration]:
    """The calibrations a session's solves made, oldest first (``with_inputs``: their
    inputs loaded too, in one more query)."""
    query = select(Calibration).where(Calibration.session_id == session_id)
    if with_inputs:
        query = query.options(selectinload(Calibration.inputs_row))
    return list(session.scalars(query.order_by(Calibration.id)))


def _prefixed(exc: InputError, prefix: str) -> InputError:
    return InputError(exc.message, f"{prefix}.{exc.field}" if exc.field else prefix)


def _solve_flexible(
    session: Session, run: CalibrationSession, station: Station, who: str
) -> list[Calibration]:
    scans = [item.body for item in inputs_of(session, run.id, "sphere_scan")]
    if not scans:
        raise ConflictError("add sphere scans before solving", "scans")
    radius = run.params.get("sphere_radius_mm")
    if radius is None:
        spheres = station.config.get("spheres") or [{}]
        radius = spheres[0].get("radius_mm")
    model, robot = robot_models.robot_model_in_force(session, station.id)
    corrected, correction = _scan_flange_poses(robot, scans)
    body: dict[str, Any] = {"sphere_radius_mm": radius, "scans": corrected}
    for key in ("method", "centre_side"):
        if run.params.get(key) is not None:
            body[key] = run.params[key]
    answer = solve("flexible", body)
    through = model.id if model is not None else None
    flexible = next(s for s in sensors_of(session, station.id) if s.kind == "flexible")
    return [
        calibrations.record_calibration(
            session,
            flexible,
            answer["T_flange_sensor"],
            inputs={**body, "robot_model_id": through, **correction},
            result={**answer, "robot_model_id": through},
            residuals=answer["residuals_mm"],
            residual_rms=answer["residual_rms_mm"],
            warnings=answer["warnings"],
            who=who,
            session_id=run.id,
        )
    ]


def _scan_flange_poses(
    robot: RobotCalibration | None, scans: Sequence[Mapping[str, Any]]
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The sphere scans as the contract's flexible solve takes them, each with the flange
    pose where the flange really was: the robot model's rule
    (:meth:`~backend.engine.robot_calibration.RobotCalibration.T_base_flange_at`, from the
    joints the scan recorded, else the nominal inverse kinematics of its reported pose);
    with the nominal robot, the reported pose. Also answers what the stored inputs keep
    of the correction (the reported poses and joints, and where each flange pose came
    from)."""
    contract = [{k: v for k, v in scan.items() if k != "joints_deg"} for scan in scans]
    if robot is None:
        return contract, {}
    reported = [
        parse_pose(scan["T_base_flange"], f"scans[{k}].T_base_flange")
        for k, scan in enumerate(scans)
    ]
    joints = [scan.get("joints_deg") for scan in scans]
    try:
        T = robot.T_base_flange_at(np.stack(reported), joints)
    except InputError as exc:
        raise _prefixed(exc, "scans") from exc
    for scan, T_base_flange in zip(contract, T, strict=True):
        scan["T_base_flange"] = as_nested_list(T_base_flange)
    return contract, {
        "T_base_flange_reported": [as_nested_list(T_r) for T_r in reported],
        "joints_deg": joints,
        "flange_correction": [
            "nominal inverse kinematics of the reported pose" if q is None else "recorded joints"
            for q in joints
        ],
    }


def _camera(params: Mapping[str, Any], view: Mapping[str, Any]) -> dict[str, Any]:
    """A contract camera: the sensor's configured ``K``/``dist`` unless the capture gives
    them, and the side of the face it sees (the station's target geometry,
    :data:`~backend.station.config.FACE_TOWARD_CAMERA`) unless the capture says."""
    camera = {"K": params.get("K"), "dist": params.get("dist")}
    camera["face_toward_camera"] = FACE_TOWARD_CAMERA
    camera.update({k: v for k, v in view.items() if v is not None})
    return camera


def _stationary_body(
    station: Station,
    flexible: Sensor,
    sensor: Sensor,
    T_flange_flex: Any,
    robot: RobotCalibration | None,
    capture: Mapping[str, Any],
    field: str,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The contract's stationary body (Eq. 23) of one target capture with hand-eye
    ``T_flange_flex``, and what the stored inputs keep of the flange correction."""
    target = station.config.get("target") or {}
    T_base_flange, correction = _flange_pose_at(robot, capture, field)
    body: dict[str, Any] = {
        "T_base_flange": T_base_flange,
        "T_flange_flex": T_flange_flex,
        "target": {
            "holes_front_mm": target.get("holes_front_mm"),
            "holes_back_mm": target.get("holes_back_mm"),
            "T_front_back": target.get("T_front_back"),
        },
        "flex": _camera(flexible.params, capture["flex"]),
        "stationary": _camera(sensor.params, capture["stationary"]),
    }
    return body, correction


def _solve_stationary(
    session: Session, run: CalibrationSession, station: Station, who: str
) -> list[Calibration]:
    captures = inputs_of(session, run.id)
    if not captures:
        raise ConflictError("add target captures before solving", "captures")
    sensors = {s.id: s for s in sensors_of(session, station.id)}
    flexible = next(s for s in sensors.values() if s.kind == "flexible")
    hand_eye_id = calibrations.active_calibration_id(session, flexible.id)
    if hand_eye_id is None:
        raise ConflictError(
            "the flexible sensor has no active hand-eye calibration: solve and activate it first",
            "flexible",
        )
    hand_eye = calibrations.get_calibration(session, hand_eye_id)
    T_flange_flex = hand_eye.T
    model, robot = robot_models.robot_model_in_force(session, station.id)
    latest = {capture.sensor_id: (k, capture) for k, capture in enumerate(captures)}
    made = []
    for sensor_id, (k, capture) in sorted(latest.items(), key=lambda item: item[1][0]):
        assert sensor_id is not None  # captures always name their sensor
        sensor = sensors[sensor_id]
        body, correction = _stationary_body(
            station, flexible, sensor, T_flange_flex, robot, capture.body, f"captures[{k}]"
        )
        if run.params.get("method") is not None:
            body["method"] = run.params["method"]
        try:
            answer = solve("stationary", body)
        except InputError as exc:
            raise _prefixed(exc, f"captures[{k}]") from exc
        made.append(
            calibrations.record_calibration(
                session,
                sensor,
                answer["T_base_sensor"],
                inputs={
                    **body,
                    "hand_eye_calibration_id": hand_eye_id,
                    "robot_model_id": model.id if model is not None else None,
                    **correction,
                },
                result=answer,
                residuals=answer["reprojection_rms_px"],
                residual_rms=None,
                warnings=answer["warnings"],
                who=who,
                session_id=run.id,
            )
        )
    return made


def _flange_pose_at(
    robot: RobotCalibration | None, capture: Mapping[str, Any], field: str
) -> tuple[Any, dict[str, Any]]:
    """The flange pose a target capture was taken at, for Eq. 23.

    With the nominal robot in force: the pose the controller reported. With a robot model
    (``robot``): its rule,
    :meth:`~backend.engine.robot_calibration.RobotCalibration.T_base_flange_at` (the
    calibrated forward kinematics of the joints the capture recorded, else of the joints
    the nominal inverse kinematics puts at the reported pose). Also answers what the
    stored inputs keep of the correction.
    """
    reported = capture["T_base_flange"]
    if robot is None:
        return reported, {}
    T_reported = parse_pose(reported, f"{field}.T_base_flange")
    joints = capture.get("joints_deg")
    try:
        T = robot.T_base_flange_at(
            T_reported, None if joints is None else np.asarray(joints, dtype=float)
        )
    except InputError as exc:
        raise _prefixed(exc, field) from exc
    source = (
        "nominal inverse kinematics of the reported pose" if joints is None else "recorded joints"
    )
    return as_nested_list(T), {
        "T_base_flange_reported": as_nested_list(T_reported),
        "flange_correction": source,
    }


def _robot_model_with(
    session: Session, station_id: int, hand_eye: Calibration
) -> tuple[RobotModel | None, RobotCalibration | None]:
    """The robot model in force once ``hand_eye`` is: a robot calibration's own model (its
    activation puts it in force), else the one in force now."""
    model = robot_models.identified_model_of(session, hand_eye.id)
    if model is not None:
        return model, robot_models.robot_of(model)
    return robot_models.robot_model_in_force(session, station_id)


# --- robot sessions -----------------------------------------------------------------


def station_config(station: Station) -> StationConfig:
    """The station's configuration as imported (the parsed station YAML)."""
    return station_from_dict(station.config)


def nominal_chain(station: Station) -> SerialChain:
    """The controller's nominal kinematic chain of the station's robot."""
    return chain_from_config(station_config(station).robot)


def _flexible_sensor(session: Session, station: Station) -> Any:
    return next(s for s in sensors_of(session, station.id) if s.kind == "flexible")


def _start_hand_eye(
    session: Session, station: Station, calibration_id: int | None
) -> tuple[FloatArray, int | None]:
    """The hand-eye a robot identification starts from: calibration ``calibration_id``
    (one of the flexible sensor's), else the one in force, else the design pose."""
    flexible = _flexible_sensor(session, station)
    if calibration_id is None:
        calibration_id = calibrations.active_calibration_id(session, flexible.id)
    if calibration_id is None:
        design = station_config(station).flexible_sensor.design_pose()
        return np.asarray(design, dtype=float), None
    calibration = session.get(Calibration, calibration_id)
    if calibration is None or calibration.sensor_id != flexible.id:
        raise InvalidError(
            f"calibration {calibration_id} is not one of the flexible sensor's",
            "calibration_id",
        )
    return np.asarray(calibration.T, dtype=float), calibration.id


def _robot_run(session: Session, session_id: int) -> tuple[CalibrationSession, Station]:
    run = get_session(session, session_id)
    if run.kind != "robot":
        raise ConflictError(f"a {run.kind} session takes no robot scans or plans", "kind")
    station = session.get(Station, run.station_id)
    assert station is not None
    return run, station


def plan_robot_scans(
    session: Session,
    session_id: int,
    n_scans: int = ROBOT_SCANS,
    seed: int = 0,
    calibration_id: int | None = None,
) -> SessionInput:
    """Plan a robot session's scans and keep the plan with the session.

    The engine's :func:`~backend.engine.robot_scan_plan.plan_scans` chooses ``n_scans``
    joint sets over the station's spheres within the robot's reach and the flexible
    sensor's working distance, maximising the observability of the identification; the
    plan says the condition number and the flange accuracy to expect before any scan.
    It starts from the hand-eye of ``calibration_id``, else the one in force, else the
    design pose.
    """
    run, station = _robot_run(session, session_id)
    if not MIN_PLAN_SCANS <= n_scans <= MAX_PLAN_SCANS:
        raise InvalidError(f"a plan has {MIN_PLAN_SCANS} to {MAX_PLAN_SCANS} scans", "n_scans")
    config = station_config(station)
    T_flange_sensor0, hand_eye_id = _start_hand_eye(session, station, calibration_id)
    flexible = config.flexible_sensor
    plan = plan_scans(
        chain_from_config(config.robot),
        T_flange_sensor0,
        [(s.name, np.asarray(s.centre_base_mm, dtype=float), s.radius_mm) for s in config.spheres],
        flexible.laser_plane.as_tuple(),
        flexible.standoff_mm,
        n_scans=n_scans,
        seed=seed,
    )
    body = {
        "n_scans": n_scans,
        "seed": seed,
        "hand_eye_calibration_id": hand_eye_id,
        "T_flange_sensor0": as_nested_list(T_flange_sensor0),
        "plan": plan.as_json(),
    }
    return add_input(session, run.id, "robot_plan", body, None)


def add_robot_scan(session: Session, session_id: int, body: Mapping[str, Any]) -> SessionInput:
    """Add one robot scan: ``sphere``, ``joints_deg`` (6, deg) and the sphere centre in the
    sensor frame (``centre_mm``) or the stripe (``profile_mm``), which is fitted here
    (:func:`backend.engine.sphere_fit.sphere_centre_from_profile` with the flexible
    sensor's laser plane) and kept with its fit."""
    run, station = _robot_run(session, session_id)
    config = station_config(station)
    name = body.get("sphere")
    sphere = scanned_sphere(config, name, "sphere")
    joints = np.asarray(body["joints_deg"], dtype=float)
    check_joint_limits(config, joints, "joints_deg")
    document = dict(body)
    if body.get("profile_mm") is not None:
        fit = sphere_centre_from_profile(
            np.array(
                [[np.nan] * 3 if p is None else p for p in body["profile_mm"]], dtype=float
            ).reshape(-1, 3),
            sphere.radius_mm,
            laser_plane=config.flexible_sensor.laser_plane.as_tuple(),
            field="profile_mm",
        )
        document["fit"] = {
            "centre_mm": [float(v) for v in fit.centre_mm],
            "fit_rms_mm": float(fit.fit_rms_mm),
            "n_points_used": int(fit.n_points_used),
        }
    return add_input(session, run.id, "robot_scan", document, None)


def _scan_centre(body: Mapping[str, Any]) -> list[float]:
    centre = body["centre_mm"] if body.get("centre_mm") is not None else body["fit"]["centre_mm"]
    return [float(v) for v in centre]


def _solve_robot(
    session: Session,
    run: CalibrationSession,
    station: Station,
    who: str,
    certified_distance_mm: float,
) -> list[Calibration]:
    items = inputs_of(session, run.id, "robot_scan")
    if not items:
        raise ConflictError("add robot scans before solving", "scans")
    config = station_config(station)
    if len(config.spheres) < 2:
        raise InvalidError("a robot calibration scans two spheres; the station has one", "sphere")
    plans = inputs_of(session, run.id, "robot_plan")
    if plans:
        start = plans[-1].body
        T_flange_sensor0 = np.asarray(start["T_flange_sensor0"], dtype=float)
        hand_eye_id = start["hand_eye_calibration_id"]
    else:
        T_flange_sensor0, hand_eye_id = _start_hand_eye(session, station, None)
    scans = [
        {
            "sphere": item.body["sphere"],
            "joints_deg": [float(v) for v in item.body["joints_deg"]],
            "centre_sensor_mm": _scan_centre(item.body),
        }
        for item in items
    ]
    pair = (config.spheres[0].name, config.spheres[1].name)
    robot = identify_robot(
        chain_from_config(config.robot),
        [
            RobotScan(s["sphere"], np.asarray(s["joints_deg"]), np.asarray(s["centre_sensor_mm"]))
            for s in scans
        ],
        T_flange_sensor0,
        certified_distance_mm,
        sphere_pair=pair,
    )
    inputs = {
        "scans": scans,
        "certified_distance_mm": certified_distance_mm,
        "sphere_pair": list(pair),
        "T_flange_sensor0": as_nested_list(T_flange_sensor0),
        "hand_eye_calibration_id": hand_eye_id,
        "plan_input_id": plans[-1].id if plans else None,
    }
    residuals = [float(v) for v in robot.residuals_mm]
    result = {
        "T_flange_sensor": as_nested_list(robot.T_flange_sensor),
        "residuals_mm": residuals,
        "residual_rms_mm": float(robot.residual_rms_mm),
        "kept": list(robot.kept),
        "dropped": list(robot.dropped),
        "condition_number": float(robot.condition_number),
        "singular_values": [float(v) for v in robot.singular_values],
        "expected_flange_error_mm": float(robot.expected_flange_error_mm),
        "sphere_centres_base_mm": {
            k: [float(x) for x in v] for k, v in robot.sphere_centres_base_mm.items()
        },
        "warnings": list(robot.warnings),
        "terms": robot.terms,
        "model_selection": robot.as_json()["model_selection"],
        "held_out_rms_mm": robot.held_out_rms_mm,
        "held_out_folds": robot.held_out_folds,
        "mismatch_threshold_mm": robot.mismatch_threshold_mm,
        "model_mismatch": robot.model_mismatch,
        "robot": robot.as_json(),
    }
    calibration = calibrations.record_calibration(
        session,
        _flexible_sensor(session, station),
        robot.T_flange_sensor,
        inputs=inputs,
        result=result,
        residuals=residuals,
        residual_rms=float(robot.residual_rms_mm),
        warnings=list(robot.warnings),
        who=who,
        session_id=run.id,
        kind="robot",
    )
    robot_models.record_robot_model(
        session, station.id, robot, source="identified", who=who, calibration_id=calibration.id
    )
    return [calibration]


def solve_session(
    session: Session, session_id: int, who: str, certified_distance_mm: float | None = None
) -> list[Calibration]:
    """Solve a session's inputs; the new calibrations are stored, not activated.

    A robot session needs ``certified_distance_mm``, the certified distance of the two
    sphere centres (mm, > 0); the other kinds take none.
    """
    run = get_session(session, session_id)
    station = session.get(Station, run.station_id)
    assert station is not None
    if run.kind != "robot":
        if certified_distance_mm is not None:
            raise InvalidError(
                f"a {run.kind} session takes no certified_distance_mm", "certified_distance_mm"
            )
        if run.kind == "flexible":
            return _solve_flexible(session, run, station, who)
        return _solve_stationary(session, run, station, who)
    if certified_distance_mm is None:
        raise InvalidError(
            "a robot calibration needs the certified distance of the two sphere centres (mm)",
            "certified_distance_mm",
        )
    if not (math.isfinite(certified_distance_mm) and certified_distance_mm > 0):
        raise InvalidError(
            "the certified distance is a positive number of mm", "certified_distance_mm"
        )
    return _solve_robot(session, run, station, who, float(certified_distance_mm))


# --- previews -----------------------------------------------------------------------


def preview_stationary(
    session: Session,
    station_name: str,
    calibration_id: int,
    captures: Sequence[Mapping[str, Any]],
    field: str = "captures",
) -> list[dict[str, Any]]:
    """Eq. 23 for target captures not stored, with hand-eye calibration ``calibration_id``
    (one of the flexible sensor's, in force or not): each solved as a stationary session
    will solve it once that hand-eye is in force, corrected flange pose included (the
    robot model a robot calibration puts in force with it, else the one in force). Stores
    nothing.

    Each capture is a target capture's body with its ``sensor`` (a stationary sensor of
    the station). Each answer is the contract's, with the flange pose it took
    (``T_base_flange``) and, with a robot model, ``T_base_flange_reported`` and
    ``flange_correction``. Errors name ``{field}[k]``.
    """
    station = get_station(session, station_name)
    by_name = {s.name: s for s in sensors_of(session, station.id)}
    flexible = next(s for s in by_name.values() if s.kind == "flexible")
    hand_eye = calibrations.get_calibration(session, calibration_id)
    if hand_eye.sensor_id != flexible.id:
        raise InvalidError(
            f"calibration {calibration_id} is not one of the flexible sensor's", "calibration_id"
        )
    _, robot = _robot_model_with(session, station.id, hand_eye)
    answers = []
    for k, capture in enumerate(captures):
        sensor = by_name.get(capture["sensor"])
        if sensor is None or sensor.kind != "stationary":
            raise InvalidError(
                f"{capture['sensor']!r} is not a stationary sensor of {station_name!r}",
                f"{field}[{k}].sensor",
            )
        body, correction = _stationary_body(
            station, flexible, sensor, hand_eye.T, robot, capture, f"{field}[{k}]"
        )
        try:
            answer = solve("stationary", body)
        except InputError as exc:
            raise _prefixed(exc, f"{field}[{k}]") from exc
        answers.append({**answer, "T_base_flange": body["T_base_flange"], **correction})
    return answers
