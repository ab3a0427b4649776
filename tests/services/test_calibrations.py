"""Calibrations: immutable, one active per sensor, audited activation and stacked rollback."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from sqlalchemy.orm import Session

from backend.engine.errors import InputError
from backend.engine.frames import rot_z, transform_from_rt
from backend.services import calibrations as cal
from backend.services.errors import ConflictError, InvalidError
from backend.services.stations import get_sensor, get_station, import_station, spec_from_yaml
from db.models import Sensor
from db.session import make_engine, make_sessionmaker
from tests.services.station_builder import station_yaml


@pytest.fixture
def session(migrated_url: str) -> Iterator[Session]:
    engine = make_engine(migrated_url)
    with make_sessionmaker(engine)() as s:
        import_station(s, spec_from_yaml(station_yaml()))
        yield s
    engine.dispose()


def _sensor(session: Session, name: str) -> Sensor:
    return get_sensor(session, get_station(session, "test_cell").id, name)


def _record(session: Session, sensor_name: str, T: np.ndarray) -> int:
    row = cal.record_calibration(
        session,
        _sensor(session, sensor_name),
        T.tolist(),
        inputs={"n": 1},
        result={},
        residuals=[0.1],
        residual_rms=0.1,
        warnings=[],
        who="tech",
    )
    return row.id


def test_activate_rollback_and_audit(session: Session) -> None:
    a = _record(session, "flex", np.eye(4))
    b = _record(session, "flex", transform_from_rt(rot_z(2.0), [0.3, -0.4, 0.0]))
    c = _record(session, "flex", transform_from_rt(rot_z(-1.0), [0.0, 0.0, 1.0]))
    sensor = _sensor(session, "flex")
    assert cal.active_calibration_id(session, sensor.id) is None
    with pytest.raises(ConflictError):
        cal.rollback(session, sensor, "tech", "nothing yet")
    cal.activate(session, a, "ann", "first install")
    cal.activate(session, b, "bob", "sensor bumped")
    cal.activate(session, c, "cy", "recalibrated")
    with pytest.raises(ConflictError):
        cal.activate(session, c, "cy", "again")
    with pytest.raises(InvalidError) as refused:
        cal.activate(session, a, "cy", "  ")
    assert refused.value.field == "why"
    assert cal.rollback(session, sensor, "dee", "c was wrong").activated_id == b
    assert cal.rollback(session, sensor, "dee", "b too").activated_id == a
    assert cal.active_calibration_id(session, sensor.id) == a
    with pytest.raises(ConflictError):
        cal.rollback(session, sensor, "dee", "nothing before a")
    calibrations, events = cal.history(session, sensor)
    assert [c_.id for c_ in calibrations] == [a, b, c]
    assert [(e.action, e.activated_id, e.previous_id, e.who) for e in events] == [
        ("activate", a, None, "ann"),
        ("activate", b, a, "bob"),
        ("activate", c, b, "cy"),
        ("rollback", b, c, "dee"),
        ("rollback", a, b, "dee"),
    ]
    assert events[1].why == "sensor bumped"


def test_difference_in_mm_and_deg(session: Session) -> None:
    a = _record(session, "flex", np.eye(4))
    b = _record(session, "flex", transform_from_rt(rot_z(2.0), [0.3, -0.4, 0.0]))
    d = cal.difference(session, a, b)
    assert d.pose == "T_flange_sensor"
    assert d.translation_mm == pytest.approx((0.3, -0.4, 0.0))
    assert d.translation_norm_mm == pytest.approx(0.5)
    assert d.rotation_deg == pytest.approx(2.0)
    s1 = _record(session, "S1", np.eye(4))
    with pytest.raises(InvalidError):
        cal.difference(session, a, s1)


def test_a_calibration_must_be_a_pose(session: Session) -> None:
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InputError) as refused:
        _record(session, "flex", bad)
    assert refused.value.field == "T_flange_sensor"
