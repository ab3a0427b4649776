"""The ingest's statements: PostgreSQL's array literals keep every double exactly, and
the in-force read names its columns."""

from __future__ import annotations

import pytest

from db.ingest import IN_FORCE_SQL, array_literal, bool_array_literal
from db.session import make_engine


def test_array_literals_read_back_as_the_same_doubles(migrated_url: str) -> None:
    values = [0.1, -0.0, 5e-324, 1.7976931348623157e308, 1e16, 1e-5, 2.0 / 3.0, -123.456]
    assert array_literal([1, 2, 3]) == "{1,2,3}"
    assert bool_array_literal([True, False]) == "{t,f}"
    engine = make_engine(migrated_url)
    if engine.dialect.name != "postgresql":
        engine.dispose()
        pytest.skip("array literals are PostgreSQL's")
    with engine.connect() as connection:
        back = connection.exec_driver_sql(
            "SELECT %s::float8[]", (array_literal(values),)
        ).scalar_one()
    engine.dispose()
    assert [v.hex() for v in back] == [v.hex() for v in values]


def test_the_in_force_read_answers_named_columns(migrated_url: str) -> None:
    engine = make_engine(migrated_url)
    sql = IN_FORCE_SQL if engine.dialect.paramstyle == "qmark" else IN_FORCE_SQL.replace("?", "%s")
    with engine.connect() as connection:
        result = connection.exec_driver_sql(sql, ("S", 1, None, "no such station"))
        names = list(result.keys())
    engine.dispose()
    assert names == [
        "station_id", "station_created_at", "sensor_id", "calibration_id",
        "calibration_created_at", "offset_set_id", "offset_set_created_at", "robot_model_id",
        "robot_model_created_at", "product_id", "product_hash", "key_product_id", "key_hash",
    ]  # fmt: skip
