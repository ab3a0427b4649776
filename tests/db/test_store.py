"""The store on both backends: migration 0001, and the constraints the design relies on."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
from sqlalchemy import inspect, text
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from db.migrate import current_revision, head_revision, upgrade
from db.models import ActiveCalibration, Calibration, Product, Sensor, Station
from db.session import make_engine, make_sessionmaker, transaction


def test_migration_creates_every_table(migrated_url: str) -> None:
    engine = make_engine(migrated_url)
    assert current_revision(engine) == head_revision() == "0009_calibration_inputs"
    tables = set(inspect(engine).get_table_names())
    assert {
        "stations",
        "sensors",
        "feature_points",
        "calibration_sessions",
        "session_inputs",
        "calibrations",
        "calibration_inputs",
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
        "point_daily",
        "cmm_daily",
        "robot_models",
        "active_robot_models",
    } <= tables
    engine.dispose()


def _station_with_sensor(session: Session) -> tuple[Station, Sensor]:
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


def test_0002_backfills_rollups_and_cmm_hybrid_values(database_url: str) -> None:
    upgrade(database_url, "0001_core")
    engine = make_engine(database_url)
    moment = "2026-03-01 10:00:00"
    statements = [
        "INSERT INTO stations (id, name, config, created_at) VALUES (1, 's', '{}', :t)",
        "INSERT INTO sensors (id, station_id, name, kind, params)"
        " VALUES (1, 1, 'S1', 'stationary', '{}')",
        "INSERT INTO feature_points (id, station_id, name, ordinal, sensor_id, nominal_x,"
        " nominal_y, nominal_z, tol_x, tol_y, tol_z) VALUES (1, 1, 'P', 0, 1, 0, 0, 0, 1, 1, 1)",
        'INSERT INTO calibrations (id, station_id, sensor_id, kind, "T", inputs, result, residuals,'
        " warnings, created_by, created_at) VALUES (1, 1, 1, 'stationary', '[]', '{}', '{}', '[]',"
        " '[]', 't', :t)",
    ]
    with engine.begin() as c:
        for sql in statements:
            c.execute(text(sql), {"t": moment})
        for pid, dev in ((1, 0.5), (2, -0.25)):
            c.execute(
                text(
                    "INSERT INTO products (id, station_id, serial, cycle, measured_at,"
                    ' received_at, ok, "T_work_base", rps_residuals, calibration_ids, raw,'
                    " request_hash) VALUES"
                    " (:id, 1, :s, 1, :t, :t, true, '[]', '{}', '{}', '{}', 'h')"
                ),
                {"id": pid, "s": f"S{pid}", "t": moment},
            )
            c.execute(
                text(
                    "INSERT INTO point_measurements (product_id, point_id, measured_at,"
                    " calibration_id, raw_x, raw_y, raw_z, base_x, base_y, base_z, work_x,"
                    " work_y, work_z, comp_x, comp_y, comp_z, dev_x, dev_y, dev_z, ok)"
                    " VALUES (:id, 1, :t, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, :d, 0, 0, :d, 0, 0, :ok)"
                ),
                {"id": pid, "t": moment, "d": dev, "ok": pid == 2},
            )
        c.execute(
            text(
                "INSERT INTO cmm_results (product_id, point_id, x, y, z, source, imported_at)"
                " VALUES (1, 1, 0.1, 0, 0, 'f', :t)"
            ),
            {"t": moment},
        )
    upgrade(database_url)
    with engine.connect() as c:
        daily = c.execute(
            text("SELECT day, n, nok, s_x, ss_x, min_x, max_x FROM point_daily")
        ).all()
        cmm = c.execute(text("SELECT hybrid_x, measured_at FROM cmm_results")).one()
        cmm_daily = c.execute(text("SELECT day, n, sh_x, sc_x, shc_x FROM cmm_daily")).all()
    assert daily == [("2026-03-01", 2, 1, 0.25, 0.3125, -0.25, 0.5)]
    assert cmm[0] == 0.5
    assert cmm_daily == [("2026-03-01", 1, 0.5, 0.1, 0.05)]
    engine.dispose()
