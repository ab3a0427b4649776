"""Plain SQL on a store at a chosen revision, for the migration tests: what a revision's
tables hold, written and read without the models (which follow the head)."""

from __future__ import annotations

import sqlalchemy as sa
from sqlalchemy import inspect

from db.session import make_engine


def rows(url: str, table: str) -> list[tuple]:
    """Every row of ``table``, in the order of its first column."""
    engine = make_engine(url)
    try:
        with engine.connect() as c:
            return [tuple(r) for r in c.execute(sa.text(f"SELECT * FROM {table} ORDER BY 1"))]
    finally:
        engine.dispose()


def execute(url: str, *statements: str) -> None:
    """Run ``statements`` in one transaction."""
    engine = make_engine(url)
    try:
        with engine.begin() as c:
            for statement in statements:
                c.execute(sa.text(statement))
    finally:
        engine.dispose()


def columns(url: str) -> dict[str, set[str]]:
    """Per table of the store, its columns' names."""
    engine = make_engine(url)
    try:
        inspector = inspect(engine)
        return {
            t: {c["name"] for c in inspector.get_columns(t)} for t in inspector.get_table_names()
        }
    finally:
        engine.dispose()
