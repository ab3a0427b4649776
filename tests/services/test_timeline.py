"""The timeline of what changed the measurement, on both stores: a robot calibration's two
events (the flexible sensor's calibration, the robot model), a stationary sensor's
calibration and its rollback, an offset set; labels, order and the time range."""

from __future__ import annotations

import numpy as np
from sqlalchemy.orm import Session

from backend.services import calibrations
from backend.services.stations import get_sensor, get_station, import_station, spec_from_config
from backend.services.timeline import station_events
from db.models import ActivationEvent
from tests.utils.drift import IN_FORCE, STATION, commission_robot
from tests.utils.seed import record_pose


def test_the_events_in_order_with_their_labels(session: Session) -> None:
    station = import_station(session, spec_from_config(STATION))
    model_id = commission_robot(session, STATION.name, IN_FORCE)
    fixed = next(s for s in STATION.sensors if s.kind == "stationary").name
    sensor = get_sensor(session, station.id, fixed)
    first = record_pose(session, sensor, np.eye(4), who="t")
    second = record_pose(session, sensor, np.eye(4), who="t")
    calibrations.activate(session, first.id, "tech", "mounted")
    calibrations.activate(session, second.id, "tech", "knocked, recalibrated")
    calibrations.rollback(session, sensor, "tech", "the new one reads wrong")
    session.add(
        ActivationEvent(
            station_id=station.id, subject="offset_set", action="activate", activated_id=7,
            previous_id=None, who="qe", why="CMM campaign",
        )
    )  # fmt: skip
    session.flush()

    found = station_events(session, STATION.name, None, None)
    assert found["station"] == STATION.name and not found["truncated"]
    events = found["events"]
    flexible = STATION.flexible_sensor.name
    robot_calibration = events[0]["activated_id"]
    assert [e["label"] for e in events] == [
        f"{flexible}: calibration #{robot_calibration} (robot)",
        f"robot model #{model_id} (robot calibration)",
        f"{fixed}: calibration #{first.id} ({first.kind})",
        f"{fixed}: calibration #{second.id} ({second.kind})",
        f"{fixed}: calibration #{first.id} ({first.kind}) (rollback)",
        "offset set #7",
    ]
    assert [e["subject"] for e in events] == [
        "calibration", "robot", "calibration", "calibration", "calibration", "offset_set"
    ]  # fmt: skip
    assert events[4]["why"] == "the new one reads wrong" and events[4]["previous_id"] == second.id
    assert [e["at"] for e in events] == sorted(e["at"] for e in events)

    later = station_events(session, STATION.name, events[3]["at"], None)["events"]
    assert [e["label"] for e in later] == [e["label"] for e in events if e["at"] >= events[3]["at"]]
    assert len(later) >= 3
    assert station_events(session, STATION.name, None, events[0]["at"])["events"] == []
    assert get_station(session, STATION.name).id == station.id
