"""Every migration runs down as well as up, and the head matches the models exactly."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import inspect

from db.base import Base
from db.migrate import (
    MIGRATIONS_DIR,
    current_revision,
    downgrade,
    head_revision,
    revisions,
    upgrade,
)
from db.session import make_engine


def _tables(url: str) -> set[str]:
    engine = make_engine(url)
    try:
        return set(inspect(engine).get_table_names()) - {"alembic_version"}
    finally:
        engine.dispose()


def test_revisions_form_one_line_to_the_head() -> None:
    chain = revisions()
    # Every file of versions/ is in the line, in the order of its number, each revision
    # stepping down to the one before it.
    assert chain == sorted(p.stem for p in (MIGRATIONS_DIR / "versions").glob("[0-9]*.py"))
    script = ScriptDirectory(str(MIGRATIONS_DIR))
    assert [script.get_revision(r).down_revision for r in chain] == [None, *chain[:-1]]
    assert chain[0] == "0001_core"
    assert chain[-1] == head_revision()


def test_each_revision_steps_down_and_up_again(database_url: str) -> None:
    chain = revisions()
    tables_at: dict[str, set[str]] = {}
    for revision in chain:
        upgrade(database_url, revision)
        tables_at[revision] = _tables(database_url)
    for lower, upper in zip(reversed(chain[:-1]), reversed(chain[1:]), strict=True):
        downgrade(database_url, lower)
        assert _tables(database_url) == tables_at[lower], f"down from {upper}"
        upgrade(database_url, upper)
        assert _tables(database_url) == tables_at[upper], f"up again to {upper}"
        downgrade(database_url, lower)
    downgrade(database_url, "base")
    assert _tables(database_url) == set()
    upgrade(database_url)
    assert _tables(database_url) == tables_at[chain[-1]]
    engine = make_engine(database_url)
    assert current_revision(engine) == head_revision()
    engine.dispose()


def test_head_schema_matches_the_models(migrated_url: str) -> None:
    import db.models  # noqa: F401  (registers every table on Base.metadata)

    engine = make_engine(migrated_url)
    try:
        with engine.connect() as connection:
            context = MigrationContext.configure(connection, opts={"compare_type": True})
            differences = compare_metadata(context, Base.metadata)
    finally:
        engine.dispose()
    assert differences == []


def test_sharded_day_rollups_fold_into_one_row_a_day_on_the_way_down(database_url: str) -> None:
    from sqlalchemy import text

    from backend.services.stations import import_station, spec_from_yaml
    from db.session import make_sessionmaker, transaction
    from tests.services.station_builder import station_yaml

    upgrade(database_url)
    engine = make_engine(database_url)
    with transaction(make_sessionmaker(engine)) as session:
        import_station(session, spec_from_yaml(station_yaml()))
    columns = ", ".join(f"{k}_{a}" for k in ("s", "ss", "min", "max") for a in "xyz")
    with engine.begin() as connection:
        point = connection.execute(text("SELECT min(id) FROM feature_points")).scalar_one()
        for shard, n, nok, v in ((0, 2, 1, 0.5), (3, 3, 0, -0.25)):
            connection.execute(
                text(
                    f"INSERT INTO point_daily (point_id, day, shard, n, nok, {columns}) "
                    f"VALUES (:p, '2026-12-12', :shard, :n, :nok, {', '.join([':v'] * 12)})"
                ),
                {"p": point, "shard": shard, "n": n, "nok": nok, "v": v},
            )
    engine.dispose()
    downgrade(database_url, "0003_cmm_rollups")
    engine = make_engine(database_url)
    with engine.connect() as connection:
        rows = connection.execute(
            text("SELECT n, nok, s_x, ss_y, min_z, max_x FROM point_daily")
        ).all()
    engine.dispose()
    assert [tuple(r) for r in rows] == [(5, 1, 0.25, 0.25, -0.25, 0.5)]
    upgrade(database_url)
