"""0007_msa_studies: a store at 0006 (a station, a product) gains an empty ``msa_studies``
and keeps the rest; a study stored at 0007 goes with the table on the way down, and the
products it named stay."""

from __future__ import annotations

from db.migrate import downgrade, upgrade
from tests.db.raw_sql import columns, execute, rows

BEFORE, HEAD = "0006_drift_checks", "0007_msa_studies"
NOW = "2026-12-17 10:00:00+00:00"


def test_msa_studies_come_and_go_keeping_the_products(database_url: str) -> None:
    upgrade(database_url, BEFORE)
    execute(
        database_url,
        f"INSERT INTO stations (id, name, config, created_at) VALUES (1, 'c', '{{}}', '{NOW}')",
        "INSERT INTO products (id, station_id, serial, cycle, measured_at, received_at, ok,"
        ' "T_work_base", rps_residuals, calibration_ids, raw, request_hash) VALUES (1, 1,'
        f" 'M1', 1, '{NOW}', '{NOW}', TRUE, '[]', '{{}}', '{{}}', '{{}}', 'h')",
    )
    products = rows(database_url, "products")
    upgrade(database_url, HEAD)
    made = columns(database_url)["msa_studies"]
    assert {"study", "product_ids", "reference_mm", "tolerance_mm", "result", "verdict"} <= made
    assert rows(database_url, "msa_studies") == []
    assert rows(database_url, "products") == products
    execute(
        database_url,
        "INSERT INTO msa_studies (station_id, study, product_ids, result, verdict, note,"
        f" created_by, created_at) VALUES (1, 'grr', '[[1]]', '[]', 'acceptable', '', 'qe',"
        f" '{NOW}')",
    )
    assert len(rows(database_url, "msa_studies")) == 1
    downgrade(database_url, BEFORE)
    assert "msa_studies" not in columns(database_url)
    assert rows(database_url, "products") == products
