"""``GET /api/v1/health`` on a migrated and on an unmigrated store."""

from __future__ import annotations

from fastapi.testclient import TestClient

from backend import __version__
from backend.api.main import create_app
from backend.settings import Settings
from db.migrate import head_revision


def test_health_reports_version_database_and_migration(client: TestClient) -> None:
    response = client.get("/api/v1/health")
    assert response.status_code == 200
    body = response.json()
    assert body["version"] == __version__
    assert body["database"] in {"sqlite", "postgresql"}
    assert body["migration"] == head_revision()
    assert body["status"] == "ok"


def test_health_is_503_on_an_unmigrated_store(database_url: str) -> None:
    if head_revision() is None:
        return  # with no migrations yet, an empty store is a migrated one
    app = create_app(Settings(DATABASE_URL=database_url))  # type: ignore[call-arg]
    with TestClient(app) as test_client:
        response = test_client.get("/api/v1/health")
    assert response.status_code == 503
    assert response.json()["status"] == "unmigrated"
    assert response.json()["migration"] is None


def test_health_is_503_when_the_database_is_unreachable() -> None:
    settings = Settings(DATABASE_URL="postgresql+psycopg://nobody@127.0.0.1:1/none")  # type: ignore[call-arg]
    app = create_app(settings)
    with TestClient(app) as test_client:
        response = test_client.get("/api/v1/health")
    assert response.status_code == 503
    assert response.headers["Retry-After"] == "5"
    assert response.json()["status"] == "database unreachable"
