"""``GET /api/v1/health``: version, database and migration state."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse
from pydantic import BaseModel
from sqlalchemy.exc import SQLAlchemyError

from backend import __version__
from backend.api.deps import EngineDep
from db.migrate import current_revision, head_revision

router = APIRouter(prefix="/health", tags=["health"])


class HealthPublic(BaseModel):
    version: str
    database: str
    migration: str | None
    migration_head: str | None
    status: str


@router.get("", response_model=HealthPublic, responses={503: {"model": HealthPublic}})
def health(engine: EngineDep) -> JSONResponse:
    """Whether the station can serve: ``ok``, ``unmigrated`` or ``database unreachable``."""
    head = head_revision()
    try:
        current = current_revision(engine)
    except SQLAlchemyError:
        current, status = None, "database unreachable"
    else:
        status = "ok" if current == head else "unmigrated"
    body = HealthPublic(
        version=__version__,
        database=engine.dialect.name,
        migration=current,
        migration_head=head,
        status=status,
    ).model_dump()
    if status == "database unreachable":
        return JSONResponse(body, status_code=503, headers={"Retry-After": "5"})
    return JSONResponse(body, status_code=200 if status == "ok" else 503)
