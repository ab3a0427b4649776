"""Stations, their sensors and feature points: imported once from the station YAML.

The YAML is parsed by the station layer (``backend.station.config.load_station``); this
module only turns its content into rows, refusing a station the inspection could not use
(unknown sensors, missing or repeated 3-2-1 locating points).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.services.errors import ConflictError, InvalidError, NotFoundError
from backend.station.config import StationConfig, parse_station_yaml, station_from_dict
from db.models import FeaturePoint, Sensor, Station

SENSOR_KINDS = ("flexible", "stationary")
RPS_ROLES = ("A", "B", "C")


@dataclass(frozen=True)
class SensorSpec:
    """A sensor as configured: ``params`` holds ``K``, ``dist``, laser plane, ... as given."""

    name: str
    kind: str
    params: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class PointSpec:
    """A feature point: nominal (work frame, mm), tolerance +/- per axis (mm)."""

    name: str
    sensor: str
    nominal_mm: tuple[float, float, float]
    tolerance_mm: tuple[float, float, float]
    rps_role: str | None = None
    robot_pose: tuple[float, ...] | None = None


@dataclass(frozen=True)
class StationSpec:
    """Everything the store keeps of a station; ``config`` is the whole parsed YAML."""

    name: str
    sensors: Sequence[SensorSpec]
    points: Sequence[PointSpec]
    config: Mapping[str, Any] = field(default_factory=dict)


def validate_spec(spec: StationSpec) -> None:
    """Refuse a station the inspection could not use, naming the field at fault."""
    sensor_names = [s.name for s in spec.sensors]
    for i, sensor in enumerate(spec.sensors):
        if sensor.kind not in SENSOR_KINDS:
            raise InvalidError(f"sensor kind must be one of {SENSOR_KINDS}", f"sensors[{i}].kind")
        if sensor_names.count(sensor.name) > 1:
            raise InvalidError(f"sensor {sensor.name!r} appears twice", f"sensors[{i}].name")
    kinds = {s.name: s.kind for s in spec.sensors}
    point_names = [p.name for p in spec.points]
    for i, point in enumerate(spec.points):
        where = f"points[{i}]"
        if point_names.count(point.name) > 1:
            raise InvalidError(f"point {point.name!r} appears twice", f"{where}.name")
        if point.sensor not in kinds:
            raise InvalidError(f"unknown sensor {point.sensor!r}", f"{where}.sensor")
        if not all(math.isfinite(v) for v in (*point.nominal_mm, *point.tolerance_mm)):
            raise InvalidError("NaN or infinite value", f"{where}.nominal_mm")
        if any(t < 0 for t in point.tolerance_mm):
            raise InvalidError(
                "a tolerance is a non-negative half-width, mm", f"{where}.tolerance_mm"
            )
        if point.rps_role is not None:
            if point.rps_role not in RPS_ROLES:
                raise InvalidError("RPS role must be A, B or C", f"{where}.rps_role")
            if kinds[point.sensor] != "stationary":
                raise InvalidError("a locating point is measured by a stationary sensor", where)
        if kinds[point.sensor] == "flexible" and point.robot_pose is None:
            raise InvalidError("a flexible-sensor point needs its taught robot pose", where)
    roles = [p.rps_role for p in spec.points if p.rps_role]
    for role in RPS_ROLES:
        if roles.count(role) != 1:
            raise InvalidError(f"exactly one locating point must have RPS role {role}", "points")


def import_station(session: Session, spec: StationSpec) -> Station:
    """Store a new station with its sensors and points (409 if the name is taken)."""
    validate_spec(spec)
    if session.scalar(select(Station.id).where(Station.name == spec.name)) is not None:
        raise ConflictError(f"station {spec.name!r} exists already", "name")
    station = Station(name=spec.name, config=dict(spec.config))
    session.add(station)
    session.flush()
    sensors = {}
    for s in spec.sensors:
        sensors[s.name] = Sensor(
            station_id=station.id, name=s.name, kind=s.kind, params=dict(s.params)
        )
        session.add(sensors[s.name])
    session.flush()
    for ordinal, p in enumerate(spec.points):
        session.add(
            FeaturePoint(
                station_id=station.id,
                name=p.name,
                ordinal=ordinal,
                sensor_id=sensors[p.sensor].id,
                nominal_x=p.nominal_mm[0],
                nominal_y=p.nominal_mm[1],
                nominal_z=p.nominal_mm[2],
                tol_x=p.tolerance_mm[0],
                tol_y=p.tolerance_mm[1],
                tol_z=p.tolerance_mm[2],
                rps_role=p.rps_role,
                robot_pose=list(p.robot_pose) if p.robot_pose is not None else None,
            )
        )
    session.flush()
    return station


def spec_from_yaml(text: str) -> StationSpec:
    """A station spec from the text of a station YAML (refused: ``InputError`` naming the field)."""
    return spec_from_config(station_from_dict(parse_station_yaml(text, "body")))


def spec_from_config(config: StationConfig) -> StationSpec:
    """A station spec from a parsed :class:`~backend.station.config.StationConfig`."""
    sensors = [
        SensorSpec(
            name=s.name,
            kind=s.kind,
            params={
                k: v for k, v in s.model_dump(mode="json").items() if k not in {"name", "kind"}
            },
        )
        for s in config.sensors
    ]
    points = [
        PointSpec(
            name=p.name,
            sensor=p.sensor,
            nominal_mm=p.nominal_work_mm,
            tolerance_mm=(p.tolerance_mm, p.tolerance_mm, p.tolerance_mm),
            rps_role=p.rps,
            robot_pose=p.taught_pose_xyzabc,
        )
        for p in config.points
    ]
    return StationSpec(
        name=config.name, sensors=sensors, points=points, config=config.model_dump(mode="json")
    )


def get_station(session: Session, name: str) -> Station:
    """The station called ``name`` (404 if none)."""
    station = session.scalar(select(Station).where(Station.name == name))
    if station is None:
        raise NotFoundError(f"no station {name!r}", "station")
    return station


def list_stations(session: Session) -> list[Station]:
    return list(session.scalars(select(Station).order_by(Station.id)))


def sensors_of(session: Session, station_id: int) -> list[Sensor]:
    return list(
        session.scalars(select(Sensor).where(Sensor.station_id == station_id).order_by(Sensor.id))
    )


def points_of(session: Session, station_id: int) -> list[FeaturePoint]:
    query = select(FeaturePoint).where(FeaturePoint.station_id == station_id)
    return list(session.scalars(query.order_by(FeaturePoint.ordinal)))


def get_sensor(session: Session, station_id: int, name: str, field_name: str = "sensor") -> Sensor:
    sensor = session.scalar(
        select(Sensor).where(Sensor.station_id == station_id, Sensor.name == name)
    )
    if sensor is None:
        raise NotFoundError(f"no sensor {name!r} on this station", field_name)
    return sensor


def point_summary(point: FeaturePoint, sensor_name: str) -> dict[str, Any]:
    """What a reader is shown of a feature point: nominal and tolerance (mm, work frame),
    measuring sensor, RPS role and taught robot pose."""
    return {
        "name": point.name,
        "sensor": sensor_name,
        "nominal_mm": (point.nominal_x, point.nominal_y, point.nominal_z),
        "tolerance_mm": (point.tol_x, point.tol_y, point.tol_z),
        "rps_role": point.rps_role,
        "robot_pose": point.robot_pose,
    }
