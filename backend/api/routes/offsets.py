"""Offset sets: compute from chosen products with CMM results (Eq. 24), review, activate."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, status
from pydantic import BaseModel, Field

from backend.api.deps import QualityCaller, ReaderCaller, SessionDep, committed
from backend.api.routes.calibrations import EventPublic, Reason, event_public
from backend.api.schemas.common import Message, Name, RowId, Strict, Text, UtcTime, from_row
from backend.services import offsets as service
from db.models import OffsetSet

router = APIRouter(tags=["offset sets"])
ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": Message},
    409: {"model": Message},
    422: {"model": Message},
}


class OffsetSetCreate(Strict):
    """The products to compute from, by serial (latest cycle) and/or by id."""

    serials: list[Name] = Field(default_factory=list, max_length=10_000)
    product_ids: list[int] = Field(default_factory=list, max_length=10_000)
    note: Text = ""


class OffsetSetPublic(BaseModel):
    id: int
    product_ids: list[int]
    note: str
    created_by: str
    created_at: UtcTime
    active: bool
    offsets_mm: dict[str, tuple[float, float, float]]


class OffsetSetsPublic(BaseModel):
    data: list[OffsetSetPublic]
    count: int
    active_id: int | None


def _public(session: Any, offset_set: OffsetSet, active_id: int | None) -> OffsetSetPublic:
    return from_row(
        OffsetSetPublic,
        offset_set,
        active=offset_set.id == active_id,
        offsets_mm=service.offset_values(session, offset_set),
    )


@router.post(
    "/stations/{station}/offset-sets",
    status_code=status.HTTP_201_CREATED,
    response_model=OffsetSetPublic,
    responses=ERRORS,
)
def compute(
    station: Name, body: OffsetSetCreate, session: SessionDep, caller: QualityCaller
) -> OffsetSetPublic:
    """Eq. 24 offsets (mean of CMM minus hybrid per point) from the chosen products."""
    offset_set = service.compute_offset_set(
        session, station, caller.name, body.serials, body.product_ids, body.note
    )
    return committed(session, _public(session, offset_set, None))


@router.get("/stations/{station}/offset-sets", response_model=OffsetSetsPublic, responses=ERRORS)
def list_sets(station: Name, session: SessionDep, _caller: ReaderCaller) -> OffsetSetsPublic:
    """Every offset set of a station and which one is in force."""
    sets, active_id = service.list_offset_sets(session, station)
    data = [_public(session, s, active_id) for s in sets]
    return OffsetSetsPublic(data=data, count=len(data), active_id=active_id)


@router.get("/offset-sets/{offset_set_id}", response_model=OffsetSetPublic, responses=ERRORS)
def read(offset_set_id: RowId, session: SessionDep, _caller: ReaderCaller) -> OffsetSetPublic:
    """One offset set with its per-point offsets (mm)."""
    offset_set = service.get_offset_set(session, offset_set_id)
    return _public(
        session, offset_set, service.active_offset_set_id(session, offset_set.station_id)
    )


@router.post("/offset-sets/{offset_set_id}/activate", response_model=EventPublic, responses=ERRORS)
def activate(
    offset_set_id: RowId, body: Reason, session: SessionDep, caller: QualityCaller
) -> EventPublic:
    """Compensate products with this offset set from now on (audited: who, when, why)."""
    event = service.activate_offset_set(session, offset_set_id, caller.name, body.why)
    return committed(session, event_public(event))
