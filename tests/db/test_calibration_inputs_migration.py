"""0009_calibration_inputs: a store at 0008 whose calibrations carry their inputs in their
rows (one of them a target capture's two images, base64) gets them in ``calibration_inputs``
as stored, byte for byte, and the rest of the store unchanged; the API shows them as
before; on the way down each calibration gets its inputs back in its row, and up again."""

from __future__ import annotations

import base64
import json
from typing import Any

import numpy as np
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlalchemy import inspect

from backend.api.main import create_app
from backend.services.keys import create_key
from backend.settings import Settings
from db.migrate import downgrade, upgrade
from db.models import Calibration
from db.session import make_engine, make_sessionmaker, transaction

BEFORE, HEAD = "0008_master_checks", "0009_calibration_inputs"
NOW = "2026-12-17 10:00:00+00:00"
#: A seeded PNG-sized payload: two "images" of 600 kB, base64 (about 800 kB each).
IMAGES = [
    base64.b64encode(np.random.default_rng(seed).bytes(600_000)).decode("ascii") for seed in (1, 2)
]
INPUTS: dict[int, dict[str, Any]] = {
    1: {"sphere_radius_mm": 12.7, "scans": [{"centre_mm": [0.1, -2.5e-300, 1e300]}]},
    2: {
        "T_base_flange": [[1.0, 0.0, 0.0, 900.125], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]],
        "flex": {"image_base64": IMAGES[0], "face_toward_camera": True, "K": [[2400.5]]},
        "stationary": {"image_base64": IMAGES[1], "face_toward_camera": True},
        "hand_eye_calibration_id": 1,
        "note": "Prüfstand µm — 検査",
        "robot_model_id": None,
    },
    3: {},
}
#: Every column of ``calibrations`` but the inputs, in a fixed order.
COLUMNS = (
    'id, station_id, sensor_id, session_id, kind, "T", result, residuals, residual_rms, '
    "warnings, created_by, created_at"
)


def _execute(url: str, *statements: str, params: list[dict[str, Any]] | None = None) -> None:
    engine = make_engine(url)
    try:
        with engine.begin() as c:
            for k, statement in enumerate(statements):
                c.execute(sa.text(statement), (params or [{}] * len(statements))[k])
    finally:
        engine.dispose()


def _rows(url: str, sql: str) -> list[tuple[Any, ...]]:
    engine = make_engine(url)
    try:
        with engine.connect() as c:
            return [tuple(r) for r in c.execute(sa.text(sql))]
    finally:
        engine.dispose()


def _columns(url: str, table: str) -> list[str]:
    engine = make_engine(url)
    try:
        return [c["name"] for c in inspect(engine).get_columns(table)]
    finally:
        engine.dispose()


def _tables(url: str) -> set[str]:
    engine = make_engine(url)
    try:
        return set(inspect(engine).get_table_names())
    finally:
        engine.dispose()


def _store_at_0006(url: str) -> None:
    """A station, its two sensors, three calibrations (the second with two images) of which
    two are in force, a product measured with one of them, and a robot model citing it."""
    upgrade(url, BEFORE)
    calibration = (
        'INSERT INTO calibrations (id, station_id, sensor_id, session_id, kind, "T", inputs,'
        " result, residuals, residual_rms, warnings, created_by, created_at) VALUES (:id, 1,"
        " :sensor, NULL, :kind, '[[1.0]]', :inputs, :result, '[0.5]', :rms, '[\"w\"]', 'tech',"
        f" '{NOW}')"
    )
    _execute(
        url,
        f"INSERT INTO stations (id, name, config, created_at) VALUES (1, 'c', '{{}}', '{NOW}')",
        "INSERT INTO sensors (id, station_id, name, kind, params) VALUES"
        " (1, 1, 'flex', 'flexible', '{}'), (2, 1, 'S01', 'stationary', '{}')",
        "INSERT INTO feature_points (id, station_id, name, ordinal, sensor_id, nominal_x,"
        " nominal_y, nominal_z, tol_x, tol_y, tol_z) VALUES (1, 1, 'P', 0, 2, 0, 0, 0, 1, 1, 1)",
        calibration,
        calibration,
        calibration,
        "INSERT INTO active_calibrations (sensor_id, calibration_id) VALUES (1, 1), (2, 2)",
        "INSERT INTO products (id, station_id, serial, cycle, measured_at, received_at, ok,"
        ' "T_work_base", rps_residuals, calibration_ids, raw, request_hash) VALUES'
        f" (1, 1, 'SN1', 1, '{NOW}', '{NOW}', TRUE, '[]', '{{}}', '{{\"S01\": 2}}', '{{}}', 'h')",
        "INSERT INTO point_measurements (product_id, point_id, measured_at, calibration_id,"
        " raw_x, raw_y, raw_z, base_x, base_y, base_z, work_x, work_y, work_z, comp_x, comp_y,"
        f" comp_z, dev_x, dev_y, dev_z, ok) VALUES (1, 1, '{NOW}', 2, 1, 2, 3, 4, 5, 6, 7, 8, 9,"
        " 10, 11, 12, 0.1, 0.2, 0.3, TRUE)",
        "INSERT INTO robot_models (id, station_id, source, calibration_id, model, note,"
        f" created_by, created_at) VALUES (1, 1, 'identified', 1, '{{}}', '', 't', '{NOW}')",
        params=[
            {},
            {},
            {},
            {"id": 1, "sensor": 1, "kind": "flexible", "inputs": json.dumps(INPUTS[1]),
             "result": '{"method": "paper"}', "rms": 0.01},
            {"id": 2, "sensor": 2, "kind": "stationary", "inputs": json.dumps(INPUTS[2]),
             "result": '{"T_base_sensor": [[1.0]]}', "rms": None},
            {"id": 3, "sensor": 2, "kind": "stationary", "inputs": json.dumps(INPUTS[3]),
             "result": "{}", "rms": None},
            {},
            {},
            {},
            {},
        ],
    )  # fmt: skip


OTHERS = (
    "SELECT * FROM active_calibrations ORDER BY 1",
    "SELECT id, serial, calibration_ids FROM products ORDER BY 1",
    "SELECT product_id, point_id, calibration_id, dev_z FROM point_measurements ORDER BY 1",
    "SELECT id, calibration_id FROM robot_models ORDER BY 1",
)


def test_inputs_move_to_their_table_and_back_intact(database_url: str) -> None:
    _store_at_0006(database_url)
    stored = _rows(database_url, "SELECT id, CAST(inputs AS TEXT) FROM calibrations ORDER BY id")
    assert [json.loads(text) for _, text in stored] == [INPUTS[1], INPUTS[2], INPUTS[3]]
    calibrations = _rows(database_url, f"SELECT {COLUMNS} FROM calibrations ORDER BY id")
    others = [_rows(database_url, sql) for sql in OTHERS]

    upgrade(database_url, HEAD)
    assert "inputs" not in _columns(database_url, "calibrations")
    moved = _rows(
        database_url,
        "SELECT calibration_id, CAST(inputs AS TEXT) FROM calibration_inputs ORDER BY 1",
    )
    assert moved == stored  # the same JSON text, byte for byte
    assert _rows(database_url, f"SELECT {COLUMNS} FROM calibrations ORDER BY id") == calibrations
    assert [_rows(database_url, sql) for sql in OTHERS] == others
    engine = make_engine(database_url)
    try:
        with make_sessionmaker(engine)() as session:
            assert {c.id: c.inputs for c in session.query(Calibration)} == INPUTS
    finally:
        engine.dispose()

    # The API shows them as it did from the calibration's row.
    settings = Settings(DATABASE_URL=database_url)  # type: ignore[call-arg]
    app = create_app(settings)
    with TestClient(app) as client:
        with transaction(app.state.sessionmaker) as session:
            key = {"X-API-Key": create_key(session, "quality")[1]}
        one = client.get("/api/v1/calibrations/2", headers=key)
        assert one.status_code == 200, one.text
        assert one.json()["inputs"] == INPUTS[2]
        assert one.json()["active"] is True
        history = client.get("/api/v1/stations/c/sensors/S01/calibrations", headers=key).json()
        assert [c["inputs"] for c in history["calibrations"]] == [INPUTS[2], INPUTS[3]]
    app.state.engine.dispose()

    downgrade(database_url, BEFORE)
    assert "calibration_inputs" not in _tables(database_url)
    assert (
        _rows(database_url, "SELECT id, CAST(inputs AS TEXT) FROM calibrations ORDER BY id")
        == stored
    )
    assert _rows(database_url, f"SELECT {COLUMNS} FROM calibrations ORDER BY id") == calibrations
    assert [_rows(database_url, sql) for sql in OTHERS] == others

    upgrade(database_url, HEAD)
    assert (
        _rows(
            database_url,
            "SELECT calibration_id, CAST(inputs AS TEXT) FROM calibration_inputs ORDER BY 1",
        )
        == stored
    )
    assert _rows(database_url, f"SELECT {COLUMNS} FROM calibrations ORDER BY id") == calibrations


def test_a_calibration_s_inputs_are_written_with_it_and_go_with_it(migrated_url: str) -> None:
    """The ORM writes a new calibration's inputs in their table; the row goes with its
    calibration (ON DELETE CASCADE), as the column did."""
    engine = make_engine(migrated_url)
    try:
        with transaction(make_sessionmaker(engine)) as session:
            session.execute(
                sa.text(
                    "INSERT INTO stations (id, name, config, created_at) VALUES (1, 'c', '{}', "
                    f"'{NOW}')"
                )
            )
            session.execute(
                sa.text(
                    "INSERT INTO sensors (id, station_id, name, kind, params) VALUES"
                    " (1, 1, 'flex', 'flexible', '{}')"
                )
            )
            session.add(
                Calibration(
                    station_id=1, sensor_id=1, kind="flexible", T=[[1.0]], inputs=INPUTS[2],
                    result={}, residuals=[], warnings=[], created_by="t",
                )
            )  # fmt: skip
        assert _rows(migrated_url, "SELECT count(*) FROM calibration_inputs") == [(1,)]
        with engine.begin() as c:
            c.execute(sa.text("DELETE FROM calibrations"))
        assert _rows(migrated_url, "SELECT count(*) FROM calibration_inputs") == [(0,)]
    finally:
        engine.dispose()
