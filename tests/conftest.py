"""Shared fixtures: a fresh, migrated store on SQLite and on PostgreSQL.

The PostgreSQL half runs when ``DATABASE_URL`` names a PostgreSQL server or ``CI=true``
(then 127.0.0.1:5432, database ``test``); otherwise it is skipped with one line saying so.
Each test gets its own schema there, so runs never see each other's rows.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator
from urllib.parse import quote

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text

from backend.api.main import create_app
from backend.settings import Settings, get_settings
from db.migrate import upgrade

# The builders' own checks (tests/utils/bodies.py) report as the tests' asserts do.
pytest.register_assert_rewrite("tests.utils")

CI_POSTGRES_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
POSTGRES_HINT = (
    "PostgreSQL tests skipped: set DATABASE_URL=postgresql+psycopg://USER@HOST:5432/DB "
    "(or CI=true for 127.0.0.1:5432/test) to run them"
)


def postgres_url() -> str | None:
    """The PostgreSQL server the suite may use, or ``None``."""
    url = os.environ.get("DATABASE_URL", "")
    if url.startswith("postgresql"):
        return Settings(DATABASE_URL=url).database_url  # type: ignore[call-arg]
    if os.environ.get("CI") == "true":
        return CI_POSTGRES_URL
    return None


def pytest_report_header() -> str:
    return (
        f"store backends: sqlite, postgresql at {postgres_url()}"
        if postgres_url()
        else f"store backends: sqlite only. {POSTGRES_HINT}"
    )


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    """Every store test runs on both backends, but for those marked ``sqlite_only``."""
    if "database_url" in metafunc.fixturenames:
        sqlite_only = metafunc.definition.get_closest_marker("sqlite_only") is not None
        backends = ["sqlite"] if sqlite_only else ["sqlite", "postgresql"]
        metafunc.parametrize("database_url", backends, indirect=True)


@pytest.fixture(autouse=True)
def fresh_settings() -> Iterator[None]:
    """Every test reads its own environment: ``get_settings`` is cached per process, and a
    CLI test run with ``DATABASE_URL`` set must not leave its store to the next test."""
    get_settings.cache_clear()
    yield
    get_settings.cache_clear()


@pytest.fixture
def database_url(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    """An empty database on each backend (not migrated)."""
    if request.param == "sqlite":
        yield f"sqlite:///{tmp_path_factory.mktemp('db') / 'hvi.db'}"
        return
    server = postgres_url()
    if server is None:
        pytest.skip(POSTGRES_HINT)
    schema = f"t_{uuid.uuid4().hex[:12]}"
    admin = create_engine(server)
    with admin.begin() as connection:
        connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    sep = "&" if "?" in server else "?"
    yield f"{server}{sep}options={quote(f'-csearch_path={schema}')}"
    with admin.begin() as connection:
        connection.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
    admin.dispose()


@pytest.fixture
def migrated_url(database_url: str) -> str:
    """A database on each backend, migrated to the newest revision."""
    upgrade(database_url)
    return database_url


@pytest.fixture
def settings(migrated_url: str) -> Settings:
    return Settings(DATABASE_URL=migrated_url)  # type: ignore[call-arg]


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    """The REST API on a migrated store, on each backend."""
    app = create_app(settings)
    with TestClient(app) as test_client:
        yield test_client
    app.state.engine.dispose()
