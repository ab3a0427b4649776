"""Exports of a product range as CSV or Q-DAS DFQ (quality engineers and admins)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import PlainTextResponse

from backend.api.deps import QualityCaller, RangeDep, SessionDep
from backend.api.schemas.common import READ_ERRORS as ERRORS
from backend.api.schemas.common import Name
from backend.services import exports as service

router = APIRouter(prefix="/exports", tags=["exports"])


@router.get("/{station}/products.csv", response_class=PlainTextResponse, responses=ERRORS)
def products_csv(
    station: Name,
    session: SessionDep,
    _caller: QualityCaller,
    span: RangeDep,
) -> PlainTextResponse:
    """Every stored value of the products in range, one row per product and point."""
    return PlainTextResponse(
        service.export_csv(session, station, span.start, span.end), media_type="text/csv"
    )


@router.get("/{station}/products.dfq", response_class=PlainTextResponse, responses=ERRORS)
def products_dfq(
    station: Name,
    session: SessionDep,
    _caller: QualityCaller,
    span: RangeDep,
) -> PlainTextResponse:
    """The compensated values of the products in range as a Q-DAS DFQ file."""
    return PlainTextResponse(service.export_dfq(session, station, span.start, span.end))
