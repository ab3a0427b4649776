"""0008_master_checks: a store at 0007 (a station, a drift check) gains empty
``master_references`` and ``master_checks`` and keeps the rest; a reference and a check
stored at 0007 go with the tables on the way down, the calibrations they made stay."""

from __future__ import annotations

from db.migrate import downgrade, upgrade
from tests.db.raw_sql import columns, execute, rows

BEFORE, HEAD = "0007_msa_studies", "0008_master_checks"
NOW = "2026-12-17 10:00:00+00:00"


def test_master_checks_come_and_go_keeping_the_calibrations(database_url: str) -> None:
    upgrade(database_url, BEFORE)
    execute(
        database_url,
        f"INSERT INTO stations (id, name, config, created_at) VALUES (1, 'c', '{{}}', '{NOW}')",
        "INSERT INTO sensors (id, station_id, name, kind, params) VALUES (1, 1, 'S01',"
        " 'stationary', '{}')",
        'INSERT INTO calibrations (id, station_id, sensor_id, kind, "T", inputs, result,'
        " residuals, warnings, created_by, created_at) VALUES (1, 1, 1, 'stationary', '[]',"
        f" '{{}}', '{{}}', '[]', '[]', 't', '{NOW}')",
        "INSERT INTO active_calibrations (sensor_id, calibration_id) VALUES (1, 1)",
    )
    calibrations = rows(database_url, "calibrations")
    upgrade(database_url, HEAD)
    made = columns(database_url)
    assert {"verdict", "limit_mm", "shift_max_mm", "proposed", "alarm", "result"} <= made[
        "master_checks"
    ]
    assert {"points", "loads", "calibration_ids", "why"} <= made["master_references"]
    assert rows(database_url, "master_checks") == rows(database_url, "master_references") == []
    assert rows(database_url, "calibrations") == calibrations
    execute(
        database_url,
        "INSERT INTO master_references (id, station_id, serial, loads, points, calibration_ids,"
        f" why, created_by, created_at) VALUES (1, 1, 'MASTER', 5, '{{}}', '{{}}', 'day 0', 't',"
        f" '{NOW}')",
        "INSERT INTO master_checks (station_id, reference_id, loads, calibration_ids, limit_mm,"
        " verdict, shift_max_mm, flexible_residual_rms_mm, plausible, alarm, result, proposed,"
        " applied_calibration_ids, created_by, created_at) VALUES (1, 1, 2, '{}', 0.05, 'out',"
        f" 0.07, 0.05, TRUE, '', '{{}}', '{{}}', '{{\"S01\": 2}}', 'plc', '{NOW}')",
        'INSERT INTO calibrations (id, station_id, sensor_id, kind, "T", inputs, result,'
        " residuals, warnings, created_by, created_at) VALUES (2, 1, 1, 'stationary', '[]',"
        f" '{{\"master_check_id\": 1}}', '{{}}', '[]', '[]', 'plc', '{NOW}')",
    )
    assert len(rows(database_url, "master_checks")) == 1
    made = rows(database_url, "calibrations")
    downgrade(database_url, BEFORE)
    assert not {"master_checks", "master_references"} & set(columns(database_url))
    assert rows(database_url, "calibrations") == made
    upgrade(database_url, HEAD)
    assert rows(database_url, "master_checks") == []
