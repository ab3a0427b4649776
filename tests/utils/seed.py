"""Seeding a store for tests: calibrations put in force without a solve.

No route records a calibration without solving one, so tests that need known poses in
force record them through the calibrations service.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import numpy as np
from sqlalchemy.orm import Session

from backend.services import calibrations
from backend.services.stations import get_sensor, get_station
from db.models import Calibration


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
    """Record ``T`` (the sensor's ``T_flange_sensor`` or ``T_base_sensor``) and activate it.

    ``age`` back-dates the calibration, for tests of calibration-age warnings. Returns the
    calibration's id.
    """
    target = get_sensor(session, get_station(session, station).id, sensor)
    made = calibrations.record_calibration(
        session,
        target,
        np.asarray(T).tolist(),
        inputs={},
        result={},
        residuals=[],
        residual_rms=None,
        warnings=[],
        who=who,
    )
    if age is not None:
        session.get_one(Calibration, made.id).created_at = datetime.now(UTC) - age
    calibrations.activate(session, made.id, who, reason)
    return int(made.id)
