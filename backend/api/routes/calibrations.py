"""Calibrations: review one, activate it, a sensor's history and rollback, and a difference.

Technicians (and admins) activate and roll back; every reader may look. Activation and
rollback need a reason and are audited with the caller's key name and the time.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Query
from pydantic import BaseModel

from backend.api.deps import ReaderCaller, SessionDep, TechnicianCaller, committed
from backend.api.schemas.common import Message, Name, RowId, Strict, Text, UtcTime, from_row
from backend.services import calibrations as service
from backend.services.stations import get_sensor, get_station
from db.models import ActivationEvent, Calibration

router = APIRouter(tags=["calibrations"])


class CalibrationPublic(BaseModel):
    id: int
    sensor_id: int
    session_id: int | None
    kind: str
    pose: str
    T: list[list[float]]
    residuals: Any
    residual_rms: float | None
    warnings: list[str]
    result: dict[str, Any]
    inputs: dict[str, Any]
    created_by: str
    created_at: UtcTime
    active: bool


class EventPublic(BaseModel):
    id: int
    action: str
    activated_id: int
    previous_id: int | None
    who: str
    why: str
    at: UtcTime


class HistoryPublic(BaseModel):
    sensor: str
    active_id: int | None
    calibrations: list[CalibrationPublic]
    events: list[EventPublic]


class Reason(Strict):
    why: Text


class FlangeDifference(BaseModel):
    """How far two robot models put the flange apart over the robot scans' joints, mm."""

    poses: int
    median_mm: float
    rms_mm: float
    max_mm: float


class DifferencePublic(BaseModel):
    a: int
    b: int
    pose: str
    translation_mm: tuple[float, float, float]
    translation_norm_mm: float
    rotation_deg: float
    T_a_b: list[list[float]]
    flange: FlangeDifference | None = None


def calibration_public(calibration: Calibration, active_id: int | None) -> CalibrationPublic:
    return from_row(
        CalibrationPublic,
        calibration,
        pose=service.POSE_OF_KIND[calibration.kind],
        active=calibration.id == active_id,
    )


def event_public(event: ActivationEvent) -> EventPublic:
    """The audit record of an activation or rollback, of a calibration or an offset set."""
    return from_row(EventPublic, event)


ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": Message},
    409: {"model": Message},
    422: {"model": Message},
}


@router.get("/calibrations/diff", response_model=DifferencePublic, responses=ERRORS)
def difference(
    session: SessionDep,
    _caller: ReaderCaller,
    a: int = Query(ge=1, le=2**31 - 1),
    b: int = Query(ge=1, le=2**31 - 1),
) -> DifferencePublic:
    """How far calibration ``b`` moves the sensor from ``a``: mm and degrees; with a robot
    calibration, also how far the two robot models move the flange (``flange``)."""
    d = service.difference(session, a, b)
    return DifferencePublic(**d.__dict__)


@router.get("/calibrations/{calibration_id}", response_model=CalibrationPublic, responses=ERRORS)
def read_calibration(
    calibration_id: RowId, session: SessionDep, _caller: ReaderCaller
) -> CalibrationPublic:
    """Review a calibration: its inputs, result, residuals and warnings."""
    calibration = service.get_calibration(session, calibration_id)
    return calibration_public(
        calibration, service.active_calibration_id(session, calibration.sensor_id)
    )


@router.post(
    "/calibrations/{calibration_id}/activate", response_model=EventPublic, responses=ERRORS
)
def activate(
    calibration_id: RowId, body: Reason, session: SessionDep, caller: TechnicianCaller
) -> EventPublic:
    """Put a calibration in force for its sensor (audited: who, when, why)."""
    event = service.activate(session, calibration_id, caller.name, body.why)
    return committed(session, event_public(event))


@router.get(
    "/stations/{station}/sensors/{sensor}/calibrations",
    response_model=HistoryPublic,
    responses=ERRORS,
)
def sensor_history(
    station: Name, sensor: Name, session: SessionDep, _caller: ReaderCaller
) -> HistoryPublic:
    """Every calibration of a sensor and every activation and rollback, oldest first."""
    row = get_sensor(session, get_station(session, station).id, sensor)
    calibrations, events = service.history(session, row, with_inputs=True)
    active_id = service.active_calibration_id(session, row.id)
    return HistoryPublic(
        sensor=row.name,
        active_id=active_id,
        calibrations=[calibration_public(c, active_id) for c in calibrations],
        events=[event_public(e) for e in events],
    )


@router.post(
    "/stations/{station}/sensors/{sensor}/rollback", response_model=EventPublic, responses=ERRORS
)
def rollback(
    station: Name, sensor: Name, body: Reason, session: SessionDep, caller: TechnicianCaller
) -> EventPublic:
    """Put back the calibration that was in force before the current one (audited)."""
    row = get_sensor(session, get_station(session, station).id, sensor)
    return committed(session, event_public(service.rollback(session, row, caller.name, body.why)))
