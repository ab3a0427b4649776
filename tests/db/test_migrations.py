"""Every migration runs down as well as up, and the head matches the models exactly."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import inspect

from db.base import Base
from db.migrate import current_revision, downgrade, head_revision, revisions, upgrade
from db.session import make_engine


def _tables(url: str) -> set[str]:
    engine = make_engine(url)
    try:
        return set(inspect(engine).get_table_names()) - {"alembic_version"}
    finally:
        engine.dispose()


def test_revisions_form_one_line_to_the_head() -> None:
    chain = revisions()
    assert chain[0] == "0001_core"
    assert chain[-1] == head_revision()
    assert len(chain) == len(set(chain))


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
