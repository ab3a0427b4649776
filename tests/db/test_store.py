"""The store on both backends: migration 0001, and the constraints the design relies on."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
from sqlalchemy import inspect
from sqlalchemy.exc import IntegrityError

from db.migrate import current_revision, head_revision
from db.models import ActiveCalibration, Calibration, Product, Sensor, Station
from db.session import make_engine, make_sessionmaker, transaction


def test_migration_creates_every_table(migrated_url: str) -> None:
    engine = make_engine(migrated_url)
    assert current_revision(engine) == head_revision() == "0001_core"
    tables = set(inspect(engine).get_table_names())
    assert {
        "stations",
        "sensors",
        "feature_points",
        "calibration_sessions",
        "session_inputs",
        "calibrations",
        "active_calibrations",
        "activation_events",
        "products",
        "point_measurements",
        "cmm_results",
        "offset_sets",
        "offset_values",
        "active_offset_sets",
        "idempotency_records",
        "api_keys",
    } <= tables
    engine.dispose()


def _station_with_sensor(session: object) -> tuple[Station, Sensor]:
    from sqlalchemy.orm import Session

    assert isinstance(session, Session)
    station = Station(name="s", config={})
    session.add(station)
    session.flush()
    sensor = Sensor(station_id=station.id, name="flex", kind="flexible", params={})
    session.add(sensor)
    session.flush()
    return station, sensor


def _calibration(station: Station, sensor: Sensor) -> Calibration:
    return Calibration(
        station_id=station.id,
        sensor_id=sensor.id,
        kind="flexible",
        T=[[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]],
        inputs={},
        result={},
        residuals=[],
        warnings=[],
        created_by="t",
    )


def test_at_most_one_active_calibration_per_sensor(migrated_url: str) -> None:
    engine = make_engine(migrated_url)
    factory = make_sessionmaker(engine)
    with transaction(factory) as session:
        station, sensor = _station_with_sensor(session)
        first, second = _calibration(station, sensor), _calibration(station, sensor)
        session.add_all([first, second])
        session.flush()
        session.add(ActiveCalibration(sensor_id=sensor.id, calibration_id=first.id))
        ids = (sensor.id, second.id)
    with pytest.raises(IntegrityError), transaction(factory) as session:
        session.add(ActiveCalibration(sensor_id=ids[0], calibration_id=ids[1]))
    engine.dispose()


def test_station_serial_cycle_is_unique(migrated_url: str) -> None:
    engine = make_engine(migrated_url)
    factory = make_sessionmaker(engine)

    def product(station_id: int) -> Product:
        return Product(
            station_id=station_id,
            serial="X1",
            cycle=1,
            measured_at=datetime(2026, 1, 1, tzinfo=UTC),
            ok=True,
            T_work_base=[],
            rps_residuals={},
            calibration_ids={},
            raw={},
            request_hash="0" * 64,
        )

    with transaction(factory) as session:
        station, _ = _station_with_sensor(session)
        session.add(product(station.id))
        station_id = station.id
    with pytest.raises(IntegrityError), transaction(factory) as session:
        session.add(product(station_id))
    engine.dispose()
