"""0006_drift_checks: a store at 0005 (a robot model in force, a drift model of it) gains an
empty ``drift_checks`` and keeps the rest; a check stored at 0006 goes with the table on
the way down, and the robot layer stays as it was."""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy import inspect

from db.migrate import downgrade, upgrade
from db.session import make_engine

BEFORE, HEAD = "0005_robot_layer", "0006_drift_checks"
NOW = "2026-12-17 10:00:00+00:00"


def _rows(url: str, table: str) -> list[tuple]:
    engine = make_engine(url)
    try:
        with engine.connect() as c:
            return [tuple(r) for r in c.execute(sa.text(f"SELECT * FROM {table} ORDER BY 1"))]
    finally:
        engine.dispose()


def _execute(url: str, *statements: str) -> None:
    engine = make_engine(url)
    try:
        with engine.begin() as c:
            for statement in statements:
                c.execute(sa.text(statement))
    finally:
        engine.dispose()


def test_drift_checks_come_and_go_keeping_the_robot_layer(database_url: str) -> None:
    upgrade(database_url, BEFORE)
    _execute(
        database_url,
        f"INSERT INTO stations (id, name, config, created_at) VALUES (1, 'c', '{{}}', '{NOW}')",
        "INSERT INTO robot_models (id, station_id, source, model, note, created_by, created_at)"
        f" VALUES (1, 1, 'identified', '{{}}', '', 't', '{NOW}')",
        "INSERT INTO robot_models (id, station_id, source, parent_id, drift_check_id, model,"
        f" note, created_by, created_at) VALUES (2, 1, 'drift', 1, 7, '{{}}', '', 't', '{NOW}')",
        "INSERT INTO active_robot_models (station_id, robot_model_id) VALUES (1, 2)",
    )
    models, active = _rows(database_url, "robot_models"), _rows(database_url, "active_robot_models")
    upgrade(database_url, HEAD)
    engine = make_engine(database_url)
    try:
        columns = {c["name"] for c in inspect(engine).get_columns("drift_checks")}
    finally:
        engine.dispose()
    assert {"verdict", "limit_mm", "residual_rms_mm", "proposed", "alarm"} <= columns
    assert _rows(database_url, "drift_checks") == []
    assert _rows(database_url, "robot_models") == models
    _execute(
        database_url,
        "INSERT INTO sensors (id, station_id, name, kind, params) VALUES (1, 1, 'flex',"
        " 'flexible', '{}')",
        'INSERT INTO calibrations (id, station_id, sensor_id, kind, "T", inputs, result,'
        " residuals, warnings, created_by, created_at) VALUES (1, 1, 1, 'robot', '[]', '{}',"
        f" '{{}}', '[]', '[]', 't', '{NOW}')",
        "INSERT INTO drift_checks (station_id, robot_model_id, hand_eye_calibration_id, scans,"
        " limit_mm, verdict, residual_rms_mm, residual_max_mm, residual_rms_after_mm,"
        " plausible, alarm, result, proposed, created_by, created_at) VALUES (1, 2, 1, '[]',"
        f" 0.05, 'ok', 0.02, 0.03, 0.01, TRUE, '', '{{}}', '{{}}', 'plc', '{NOW}')",
    )
    assert len(_rows(database_url, "drift_checks")) == 1
    downgrade(database_url, BEFORE)
    engine = make_engine(database_url)
    try:
        assert "drift_checks" not in inspect(engine).get_table_names()
    finally:
        engine.dispose()
    assert _rows(database_url, "robot_models") == models
    assert _rows(database_url, "active_robot_models") == active
