"""Reading a store from a test: how many rows each table holds."""

from __future__ import annotations

from sqlalchemy import func, select

from db.models import Base
from db.session import make_engine, make_sessionmaker


def row_counts(database_url: str, *models: type[Base]) -> dict[str, int]:
    """Each model's class name -> its row count in the store at ``database_url``."""
    engine = make_engine(database_url)
    try:
        with make_sessionmaker(engine)() as session:
            return {
                model.__name__: int(session.scalar(select(func.count()).select_from(model)) or 0)
                for model in models
            }
    finally:
        engine.dispose()
