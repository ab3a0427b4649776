"""Calibration sessions: the technician's guided runs that end in calibrations.

A ``flexible`` session collects sphere scans (the flange pose with a stripe profile or a
measured centre) and solves the hand-eye ``T_flange_sensor`` (paper section 3.1,
Eq. 9-14); a ``stationary`` session collects target captures, one or more per stationary
sensor (flange pose, the flexible camera's and the stationary camera's view of the two
target faces as images or hole centres) and solves each ``T_base_sensor`` (section 3.2,
Eq. 23) with the flexible sensor's active hand-eye. Both solves go through the solver
contract (:func:`backend.engine.contract.solve`), so the stored inputs are exactly what a
``hvi solve`` run would take. A solve makes new, inactive calibrations; the session and
its inputs are kept for review.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.engine.contract import solve
from backend.engine.errors import InputError
from backend.services import calibrations
from backend.services.errors import ConflictError, InvalidError, NotFoundError
from backend.services.stations import get_sensor, get_station, sensors_of
from db.models import Calibration, CalibrationSession, SessionInput, Station

KINDS = ("flexible", "stationary")
INPUT_OF_KIND = {"flexible": "sphere_scan", "stationary": "target_capture"}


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
    row = session.get(CalibrationSession, session_id)
    if row is None:
        raise NotFoundError(f"no calibration session {session_id}", "session_id")
    return row


def add_input(
    session: Session, session_id: int, kind: str, body: Mapping[str, Any], sensor: str | None
) -> SessionInput:
    """Add a sphere scan or a target capture (``sensor``: the stationary sensor it is for)."""
    run = get_session(session, session_id)
    if INPUT_OF_KIND[run.kind] != kind:
        raise ConflictError(f"a {run.kind} session takes {INPUT_OF_KIND[run.kind]}s", "kind")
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


def inputs_of(session: Session, session_id: int) -> list[SessionInput]:
    return list(
        session.scalars(
            select(SessionInput)
            .where(SessionInput.session_id == session_id)
            .order_by(SessionInput.id)
        )
    )


def calibrations_of(session: Session, session_id: int) -> list[Calibration]:
    return list(
        session.scalars(
            select(Calibration).where(Calibration.session_id == session_id).order_by(Calibration.id)
        )
    )


def _prefixed(exc: InputError, prefix: str) -> InputError:
    return InputError(exc.message, f"{prefix}.{exc.field}" if exc.field else prefix)


def _solve_flexible(
    session: Session, run: CalibrationSession, station: Station, who: str
) -> list[Calibration]:
    scans = [item.body for item in inputs_of(session, run.id)]
    if not scans:
        raise ConflictError("add sphere scans before solving", "scans")
    radius = run.params.get("sphere_radius_mm")
    if radius is None:
        spheres = station.config.get("spheres") or [{}]
        radius = spheres[0].get("radius_mm")
    body: dict[str, Any] = {"sphere_radius_mm": radius, "scans": scans}
    for key in ("method", "centre_side"):
        if run.params.get(key) is not None:
            body[key] = run.params[key]
    answer = solve("flexible", body)
    flexible = next(s for s in sensors_of(session, station.id) if s.kind == "flexible")
    return [
        calibrations.record_calibration(
            session,
            flexible,
            answer["T_flange_sensor"],
            inputs=body,
            result=answer,
            residuals=answer["residuals_mm"],
            residual_rms=answer["residual_rms_mm"],
            warnings=answer["warnings"],
            who=who,
            session_id=run.id,
        )
    ]


def _camera(params: Mapping[str, Any], view: Mapping[str, Any]) -> dict[str, Any]:
    """A contract camera: the sensor's configured ``K``/``dist`` unless the capture gives them."""
    camera = {"K": params.get("K"), "dist": params.get("dist")}
    camera.update({k: v for k, v in view.items() if v is not None})
    return camera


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
    T_flange_flex = calibrations.get_calibration(session, hand_eye_id).T
    target = station.config.get("target") or {}
    latest = {capture.sensor_id: (k, capture) for k, capture in enumerate(captures)}
    made = []
    for sensor_id, (k, capture) in sorted(latest.items(), key=lambda item: item[1][0]):
        assert sensor_id is not None  # captures always name their sensor
        sensor = sensors[sensor_id]
        body: dict[str, Any] = {
            "T_base_flange": capture.body["T_base_flange"],
            "T_flange_flex": T_flange_flex,
            "target": {
                "holes_front_mm": target.get("holes_front_mm"),
                "holes_back_mm": target.get("holes_back_mm"),
                "T_front_back": target.get("T_front_back"),
            },
            "flex": _camera(flexible.params, capture.body["flex"]),
            "stationary": _camera(sensor.params, capture.body["stationary"]),
        }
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
                inputs={**body, "hand_eye_calibration_id": hand_eye_id},
                result=answer,
                residuals=answer["reprojection_rms_px"],
                residual_rms=None,
                warnings=answer["warnings"],
                who=who,
                session_id=run.id,
            )
        )
    return made


def solve_session(session: Session, session_id: int, who: str) -> list[Calibration]:
    """Solve a session's inputs; the new calibrations are stored, not activated."""
    run = get_session(session, session_id)
    station = session.get(Station, run.station_id)
    assert station is not None
    if run.kind == "flexible":
        return _solve_flexible(session, run, station, who)
    return _solve_stationary(session, run, station, who)
