"""What changed the station's measurement, on the products' time axis: every activation
event of the audit trail (a sensor's calibration put in force or rolled back, a robot
model in force - a robot calibration, a drift check's update, the nominal robot - and an
offset set in force), so that the trend charts draw a step in the data beside its cause.

Only small columns are read (the calibration's kind, the robot model's source): never a
calibration's inputs.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import and_, select
from sqlalchemy.orm import Session

from backend.services.stations import get_station
from backend.services.times import time_range, utc
from db.models import ActivationEvent, Calibration, RobotModel, Sensor

#: At most this many events a read (the newest of the range).
MAX_EVENTS = 1000

_ROBOT_SOURCES = {"identified": "robot calibration", "drift": "drift-check update"}


def _label(
    subject: str, action: str, activated: int | None, sensor: str | None, kind: str | None
) -> str:
    back = " (rollback)" if action == "rollback" else ""
    if subject == "calibration":
        return f"{sensor}: calibration #{activated} ({kind}){back}"
    if subject == "robot":
        if activated is None:
            return "robot: back to the nominal robot"
        return f"robot model #{activated} ({_ROBOT_SOURCES.get(kind or '', kind)}){back}"
    return f"offset set #{activated}{back}"


def station_events(
    session: Session, station_name: str, start: datetime | None, end: datetime | None
) -> dict[str, Any]:
    """The station's activation events in ``[start, end)``, oldest first (the newest
    :data:`MAX_EVENTS` of them), each with a short label for a chart."""
    station = get_station(session, station_name)
    ev = ActivationEvent
    rows = session.execute(
        select(
            ev.at,
            ev.subject,
            ev.action,
            ev.activated_id,
            ev.previous_id,
            ev.who,
            ev.why,
            Sensor.name,
            Calibration.kind,
            RobotModel.source,
        )
        .outerjoin(Sensor, Sensor.id == ev.sensor_id)
        .outerjoin(
            Calibration, and_(ev.subject == "calibration", Calibration.id == ev.activated_id)
        )
        .outerjoin(RobotModel, and_(ev.subject == "robot", RobotModel.id == ev.activated_id))
        .where(ev.station_id == station.id, *time_range(ev.at, start, end))
        .order_by(ev.at.desc(), ev.id.desc())
        .limit(MAX_EVENTS)
    ).all()
    events = []
    for at, subject, action, activated, previous, who, why, sensor, cal_kind, source in reversed(
        rows
    ):
        kind = cal_kind if subject == "calibration" else source
        events.append(
            {
                "at": utc(at),
                "subject": subject,
                "action": action,
                "activated_id": activated,
                "previous_id": previous,
                "who": who,
                "why": why,
                "sensor": sensor,
                "kind": kind,
                "label": _label(subject, action, activated, sensor, kind),
            }
        )
    return {"station": station.name, "events": events, "truncated": len(rows) == MAX_EVENTS}
