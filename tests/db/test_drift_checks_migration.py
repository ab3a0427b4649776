"""0006_drift_checks: a store at 0005 (a robot model in force, a drift model of it) gains an
empty ``drift_checks`` and keeps the rest; a check stored at 0006 goes with the table on
the way down, and the robot layer stays as it was."""

from __future__ import annotations

from db.migrate import downgrade, upgrade
from tests.db.raw_sql import columns, execute, rows

BEFORE, HEAD = "0005_robot_layer", "0006_drift_checks"
NOW = "2026-12-17 10:00:00+00:00"


def test_drift_checks_come_and_go_keeping_the_robot_layer(database_url: str) -> None:
    upgrade(database_url, BEFORE)
    execute(
        database_url,
        f"INSERT INTO stations (id, name, config, created_at) VALUES (1, 'c', '{{}}', '{NOW}')",
        "INSERT INTO robot_models (id, station_id, source, model, note, created_by, created_at)"
        f" VALUES (1, 1, 'identified', '{{}}', '', 't', '{NOW}')",
        "INSERT INTO robot_models (id, station_id, source, parent_id, drift_check_id, model,"
        f" note, created_by, created_at) VALUES (2, 1, 'drift', 1, 7, '{{}}', '', 't', '{NOW}')",
        "INSERT INTO active_robot_models (station_id, robot_model_id) VALUES (1, 2)",
    )
    models, active = rows(database_url, "robot_models"), rows(database_url, "active_robot_models")
    upgrade(database_url, HEAD)
    made = columns(database_url)["drift_checks"]
    assert {"verdict", "limit_mm", "residual_rms_mm", "proposed", "alarm"} <= made
    assert rows(database_url, "drift_checks") == []
    assert rows(database_url, "robot_models") == models
    execute(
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
    assert len(rows(database_url, "drift_checks")) == 1
    downgrade(database_url, BEFORE)
    assert "drift_checks" not in columns(database_url)
    assert rows(database_url, "robot_models") == models
    assert rows(database_url, "active_robot_models") == active
