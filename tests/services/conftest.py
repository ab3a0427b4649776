"""Fixtures of the service tests: a session on a migrated store, on each backend (a test
module that seeds its store defines its own ``session``), and a store holding the test
cell with its truth in force."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sqlalchemy.orm import Session

from db.session import make_engine, make_sessionmaker, transaction
from tests.services.station_builder import seed_truth


@pytest.fixture
def session(migrated_url: str) -> Iterator[Session]:
    engine = make_engine(migrated_url)
    with make_sessionmaker(engine)() as s:
        yield s
    engine.dispose()


@pytest.fixture
def truth_url(migrated_url: str) -> str:
    """A migrated store with the test cell imported and its truth in force."""
    engine = make_engine(migrated_url)
    with transaction(make_sessionmaker(engine)) as session:
        seed_truth(session)
    engine.dispose()
    return migrated_url
