"""The robot layer: a station's robot models, the one in force, its history, activation,
rollback and back to the nominal robot (``docs/robot_calibration.md``, "Layers").

Technicians (and admins) change what is in force, each change audited with a reason;
every reader may look. Going back to the nominal robot is refused unless the caller
states the predicted loss (``GET .../nominal-preview``).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from backend.api.deps import ReaderCaller, SessionDep, TechnicianCaller, committed
from backend.api.schemas.common import Message, Name, RowId, Strict, Text, from_row
from backend.api.schemas.robot_models import (
    BackToNominal,
    NominalPreviewPublic,
    RobotEventPublic,
    RobotModelPublic,
    RobotModelsPublic,
    RobotModelSummary,
)
from backend.services import robot_models as service
from backend.services.errors import NotFoundError
from backend.services.stations import get_station
from db.models import ActivationEvent, RobotModel, Station

router = APIRouter(tags=["robot models"])

ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": Message},
    409: {"model": Message},
    422: {"model": Message},
}


class Reason(Strict):
    why: Text


def _event(event: ActivationEvent) -> RobotEventPublic:
    return from_row(RobotEventPublic, event)


def _model_of(session: SessionDep, station: Station, robot_model_id: int) -> RobotModel:
    row = service.get_robot_model(session, robot_model_id)
    if row.station_id != station.id:
        raise NotFoundError(
            f"no robot model {robot_model_id} on station {station.name!r}", "robot_model_id"
        )
    return row


@router.get("/stations/{station}/robot-models", response_model=RobotModelsPublic, responses=ERRORS)
def list_robot_models(
    station: Name, session: SessionDep, _caller: ReaderCaller
) -> RobotModelsPublic:
    """Every robot model of the station, the one in force and every event, oldest first."""
    row = get_station(session, station)
    models, events = service.history(session, row.id)
    in_force = service.robot_model_id_in_force(session, row.id)
    return RobotModelsPublic(
        station=row.name,
        in_force_id=in_force,
        data=[RobotModelSummary(**service.summary(m, in_force)) for m in models],
        count=len(models),
        events=[_event(e) for e in events],
        warnings=service.gauge_warnings(session, row.id),
    )


@router.get(
    "/stations/{station}/robot-models/nominal-preview",
    response_model=NominalPreviewPublic,
    responses=ERRORS,
)
def nominal_preview(
    station: Name, session: SessionDep, _caller: ReaderCaller
) -> NominalPreviewPublic:
    """The predicted loss of going back to the nominal robot (409 if it is in force)."""
    return NominalPreviewPublic(
        **service.nominal_preview(session, get_station(session, station).id)
    )


@router.get(
    "/stations/{station}/robot-models/{robot_model_id}",
    response_model=RobotModelPublic,
    responses=ERRORS,
)
def read_robot_model(
    station: Name, robot_model_id: RowId, session: SessionDep, _caller: ReaderCaller
) -> RobotModelPublic:
    """One robot model whole (its identified parameters in ``model``)."""
    row = get_station(session, station)
    model = _model_of(session, row, robot_model_id)
    in_force = service.robot_model_id_in_force(session, row.id)
    return RobotModelPublic(**service.summary(model, in_force), model=model.model)


@router.post(
    "/stations/{station}/robot-models/{robot_model_id}/activate",
    response_model=RobotEventPublic,
    responses=ERRORS,
)
def activate(
    station: Name,
    robot_model_id: RowId,
    body: Reason,
    session: SessionDep,
    caller: TechnicianCaller,
) -> RobotEventPublic:
    """Put a robot model in force (audited); the hand-eye in force stays."""
    model = _model_of(session, get_station(session, station), robot_model_id)
    event = service.activate_robot_model(session, model.id, caller.name, body.why)
    return committed(session, _event(event))


@router.post(
    "/stations/{station}/robot-models/rollback", response_model=RobotEventPublic, responses=ERRORS
)
def rollback(
    station: Name, body: Reason, session: SessionDep, caller: TechnicianCaller
) -> RobotEventPublic:
    """Put back the robot model in force before the current one (audited; this layer only)."""
    row = get_station(session, station)
    return committed(
        session, _event(service.rollback_robot_model(session, row.id, caller.name, body.why))
    )


@router.post(
    "/stations/{station}/robot-models/nominal", response_model=RobotEventPublic, responses=ERRORS
)
def back_to_nominal(
    station: Name, body: BackToNominal, session: SessionDep, caller: TechnicianCaller
) -> RobotEventPublic:
    """Back to the nominal robot (audited), with the predicted loss confirmed."""
    row = get_station(session, station)
    event = service.back_to_nominal(session, row.id, caller.name, body.why, body.confirm_loss_mm)
    return committed(session, _event(event))
