"""Stations, their sensors and feature points: import the station YAML (admin), read (all)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, status
from pydantic import BaseModel
from sqlalchemy.orm import Session

from backend.api.deps import AdminCaller, AnyCaller, SessionDep, committed
from backend.api.schemas.common import Message
from backend.engine.errors import InputError
from backend.services import stations as service
from db.models import Station

router = APIRouter(prefix="/stations", tags=["stations"])


class SensorPublic(BaseModel):
    name: str
    kind: str
    params: dict[str, Any]


class PointPublic(BaseModel):
    name: str
    sensor: str
    nominal_mm: tuple[float, float, float]
    tolerance_mm: tuple[float, float, float]
    rps_role: str | None
    robot_pose: list[float] | None


class StationPublic(BaseModel):
    id: int
    name: str
    sensors: list[SensorPublic]
    points: list[PointPublic]


class StationsPublic(BaseModel):
    data: list[str]
    count: int


def _stored(session: Session, station: Station) -> StationPublic:
    sensors = service.sensors_of(session, station.id)
    points = service.points_of(session, station.id)
    names = {s.id: s.name for s in sensors}
    return StationPublic(
        id=station.id,
        name=station.name,
        sensors=[SensorPublic(name=s.name, kind=s.kind, params=s.params) for s in sensors],
        points=[
            PointPublic.model_validate(service.point_summary(p, names[p.sensor_id])) for p in points
        ],
    )


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=StationPublic,
    responses={409: {"model": Message}, 422: {"model": Message}},
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/yaml": {"schema": {"type": "string"}}},
        }
    },
)
def import_station(
    session: SessionDep, _caller: AdminCaller, body: bytes = Body(media_type="application/yaml")
) -> StationPublic:
    """Import a station YAML (``backend/station/cells/paper_cell.yaml`` is the paper's cell)."""
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError("the station file must be UTF-8 text", "body") from exc
    station = service.import_station(session, service.spec_from_yaml(text))
    return committed(session, _stored(session, station))


@router.get("", response_model=StationsPublic)
def list_stations(session: SessionDep, _caller: AnyCaller) -> StationsPublic:
    """Names of every station in the store."""
    names = [s.name for s in service.list_stations(session)]
    return StationsPublic(data=names, count=len(names))


@router.get("/{name}", response_model=StationPublic, responses={404: {"model": Message}})
def read_station(name: str, session: SessionDep, _caller: AnyCaller) -> StationPublic:
    """A station with its sensors and feature points (nominals, tolerances, RPS roles)."""
    return _stored(session, service.get_station(session, name))
