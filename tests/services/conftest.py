"""Fixtures of the service tests: a session on a migrated store, on each backend (a test
module that seeds its store defines its own ``session``)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sqlalchemy.orm import Session

from db.session import make_engine, make_sessionmaker


@pytest.fixture
def session(migrated_url: str) -> Iterator[Session]:
    engine = make_engine(migrated_url)
    with make_sessionmaker(engine)() as s:
        yield s
    engine.dispose()
