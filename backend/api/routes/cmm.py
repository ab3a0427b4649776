"""CMM results: the quality engineer uploads a CSV or Q-DAS DFQ file for a station."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Body, Query, status
from pydantic import BaseModel

from backend.api.deps import QualityCaller, SessionDep
from backend.api.schemas.common import Message, Name
from backend.services import cmm as service

router = APIRouter(tags=["cmm"])


class ImportPublic(BaseModel):
    products: int
    points: int
    unchanged: int


@router.post(
    "/stations/{station}/cmm-results",
    status_code=status.HTTP_201_CREATED,
    response_model=ImportPublic,
    responses={404: {"model": Message}, 409: {"model": Message}, 422: {"model": Message}},
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"text/plain": {"schema": {"type": "string"}}},
        }
    },
)
def import_cmm(
    station: Name,
    session: SessionDep,
    _caller: QualityCaller,
    format: Literal["csv", "dfq"] = Query(description="csv or dfq (Q-DAS AQDEF)"),
    body: bytes = Body(media_type="text/plain"),
) -> ImportPublic:
    """Import CMM values (work frame, mm) and match them to stored products by serial."""
    summary = service.import_file(session, station, f"upload.{format}", body)
    session.commit()
    return ImportPublic(**summary.__dict__)
