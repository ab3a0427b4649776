"""Seeding a store for tests and benchmarks: calibrations put in force without a solve.

No route records a calibration without solving one, so tests that need known poses in
force (design poses, identity, a simulated truth) record them through the calibrations
service.
"""

from __future__ import annotations

from collections.abc import Callable
from datetime import UTC, datetime, timedelta

import numpy as np
from sqlalchemy.orm import Session

from backend.services import calibrations
from backend.services.stations import get_sensor, get_station, sensors_of
from db.models import Calibration, Sensor


def record_pose(
    session: Session,
    sensor: Sensor,
    T: np.ndarray | list[list[float]],
    *,
    who: str,
    kind: str | None = None,
    made_at: datetime | None = None,
) -> Calibration:
    """Record ``T`` (the sensor's ``T_flange_sensor`` or ``T_base_sensor``, 4x4) as a
    calibration of ``sensor`` with no solve behind it; not active.

    ``kind`` as :func:`calibrations.record_calibration` takes it; ``made_at`` back-dates the
    calibration (for calibration-age warnings, or a year of stored products).
    """
    made = calibrations.record_calibration(
        session,
        sensor,
        np.asarray(T).tolist(),
        inputs={},
        result={},
        residuals=[],
        residual_rms=None,
        warnings=[],
        who=who,
        kind=kind,
    )
    if made_at is not None:
        made.created_at = made_at
    return made


def put_in_force(
    session: Session,
    station: str,
    sensor: str,
    T: np.ndarray,
    *,
    who: str,
    reason: str,
    age: timedelta | None = None,
) -> int:
    """Record ``T`` for the sensor named ``sensor`` and activate it.

    ``age`` back-dates the calibration, for tests of calibration-age warnings. Returns the
    calibration's id.
    """
    target = get_sensor(session, get_station(session, station).id, sensor)
    made_at = None if age is None else datetime.now(UTC) - age
    made = record_pose(session, target, T, who=who, made_at=made_at)
    calibrations.activate(session, made.id, who, reason)
    return int(made.id)


def put_all_in_force(
    session: Session,
    station_id: int,
    pose_of: Callable[[str], np.ndarray],
    *,
    who: str,
    reason: str,
    made_at: datetime | None = None,
) -> dict[int, int]:
    """For every sensor of the station, record ``pose_of(sensor name)`` and activate it.

    Returns each sensor's id -> the id of its calibration in force.
    """
    in_force = {}
    for sensor in sensors_of(session, station_id):
        made = record_pose(session, sensor, pose_of(sensor.name), who=who, made_at=made_at)
        calibrations.activate(session, made.id, who, reason)
        in_force[sensor.id] = int(made.id)
    return in_force
