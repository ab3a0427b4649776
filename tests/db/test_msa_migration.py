"""0007_msa_studies: a store at 0006 (a station, a product) gains an empty ``msa_studies``
and keeps the rest; a study stored at 0007 goes with the table on the way down, and the
products it named stay."""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy import inspect

from db.migrate import downgrade, upgrade
from db.session import make_engine

BEFORE, HEAD = "0006_drift_checks", "0007_msa_studies"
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


def _tables(url: str) -> dict[str, set[str]]:
    engine = make_engine(url)
    try:
        inspector = inspect(engine)
        return {
            t: {c["name"] for c in inspector.get_columns(t)} for t in inspector.get_table_names()
        }
    finally:
        engine.dispose()


def test_msa_studies_come_and_go_keeping_the_products(database_url: str) -> None:
    upgrade(database_url, BEFORE)
    _execute(
        database_url,
        f"INSERT INTO stations (id, name, config, created_at) VALUES (1, 'c', '{{}}', '{NOW}')",
        "INSERT INTO products (id, station_id, serial, cycle, measured_at, received_at, ok,"
        ' "T_work_base", rps_residuals, calibration_ids, raw, request_hash) VALUES (1, 1,'
        f" 'M1', 1, '{NOW}', '{NOW}', TRUE, '[]', '{{}}', '{{}}', '{{}}', 'h')",
    )
    products = _rows(database_url, "products")
    upgrade(database_url, HEAD)
    columns = _tables(database_url)["msa_studies"]
    assert {"study", "product_ids", "reference_mm", "tolerance_mm", "result", "verdict"} <= columns
    assert _rows(database_url, "msa_studies") == []
    assert _rows(database_url, "products") == products
    _execute(
        database_url,
        "INSERT INTO msa_studies (station_id, study, product_ids, result, verdict, note,"
        f" created_by, created_at) VALUES (1, 'grr', '[[1]]', '[]', 'acceptable', '', 'qe',"
        f" '{NOW}')",
    )
    assert len(_rows(database_url, "msa_studies")) == 1
    downgrade(database_url, BEFORE)
    assert "msa_studies" not in _tables(database_url)
    assert _rows(database_url, "products") == products
