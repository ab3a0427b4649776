"""Exports of a product range as CSV or Q-DAS DFQ (quality engineers and admins)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from fastapi import APIRouter, Query
from fastapi.responses import PlainTextResponse

from backend.api.deps import QualityCaller, SessionDep
from backend.api.schemas.common import Message, Name
from backend.services import exports as service

router = APIRouter(prefix="/exports", tags=["exports"])
ERRORS: dict[int | str, dict[str, Any]] = {404: {"model": Message}, 422: {"model": Message}}
Start = Query(default=None, description="From this time (inclusive, ISO 8601).")
End = Query(default=None, description="Up to this time (exclusive, ISO 8601).")


@router.get("/{station}/products.csv", response_class=PlainTextResponse, responses=ERRORS)
def products_csv(
    station: Name,
    session: SessionDep,
    _caller: QualityCaller,
    start: datetime | None = Start,
    end: datetime | None = End,
) -> PlainTextResponse:
    """Every stored value of the products in range, one row per product and point."""
    return PlainTextResponse(
        service.export_csv(session, station, start, end), media_type="text/csv"
    )


@router.get("/{station}/products.dfq", response_class=PlainTextResponse, responses=ERRORS)
def products_dfq(
    station: Name,
    session: SessionDep,
    _caller: QualityCaller,
    start: datetime | None = Start,
    end: datetime | None = End,
) -> PlainTextResponse:
    """The compensated values of the products in range as a Q-DAS DFQ file."""
    return PlainTextResponse(service.export_dfq(session, station, start, end))
