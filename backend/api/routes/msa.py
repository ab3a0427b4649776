"""MSA studies of a station over its stored products (AIAG MSA; ``backend.services.msa``).

A quality engineer (or a technician) names the products of a Type-1 study (a master part
measured repeatedly, with its reference) or of a gauge R&R (p parts x r repeats); the
study is computed per point and axis and stored, its vectors worst first.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, status

from backend.api.deps import ReaderCaller, SessionDep, committed
from backend.api.schemas.common import Message, RowId
from backend.api.schemas.msa import (
    MsaStudiesPublic,
    MsaStudyCreate,
    MsaStudyPublic,
    MsaStudySummary,
)
from backend.services import msa as service

router = APIRouter(prefix="/stations/{station}/msa-studies", tags=["msa"])
ERRORS: dict[int | str, dict[str, Any]] = {404: {"model": Message}, 422: {"model": Message}}


@router.post(
    "", status_code=status.HTTP_201_CREATED, response_model=MsaStudyPublic, responses=ERRORS
)
def create(
    station: str, body: MsaStudyCreate, session: SessionDep, caller: ReaderCaller
) -> MsaStudyPublic:
    """Compute and store a Type-1 study or a gauge R&R over the named products, per point
    and axis (422 naming the field: unknown or too few products, unbalanced parts, a
    missing reference)."""
    row = service.create_study(
        session,
        station,
        caller.name,
        body.study,
        serial=body.serial,
        serials=body.serials,
        product_ids=body.product_ids,
        reference_mm=body.reference_mm,
        tolerance_mm=body.tolerance_mm,
        points=body.points,
        note=body.note,
    )
    return committed(session, MsaStudyPublic(**service.public(row)))


@router.get("", response_model=MsaStudiesPublic, responses=ERRORS)
def list_studies(
    station: str,
    session: SessionDep,
    _caller: ReaderCaller,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> MsaStudiesPublic:
    """The station's last ``limit`` studies, newest first, without their vectors."""
    rows = service.studies_of(session, station, limit)
    data = [MsaStudySummary(**service.public(r, full=False)) for r in rows]
    return MsaStudiesPublic(data=data, count=len(data))


@router.get("/{study_id}", response_model=MsaStudyPublic, responses=ERRORS)
def read(
    station: str, study_id: RowId, session: SessionDep, _caller: ReaderCaller
) -> MsaStudyPublic:
    """One study with its vectors, worst first."""
    return MsaStudyPublic(**service.public(service.get_study(session, station, study_id)))
