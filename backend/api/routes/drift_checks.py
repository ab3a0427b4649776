"""Drift checks of a station's robot model (``docs/robot_calibration.md``, Drift check).

The PLC bridge posts one between products, the technician from the wizard: the plan's
scans (``GET .../drift-checks/plan``) go in, the check comes back with its verdict, the
residuals, the update it proposes and whether that was put in force (by the station's
``drift_check.auto_apply``); a technician applies a proposed update (``.../apply``).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, status
from sqlalchemy.orm import Session

from backend.api.deps import (
    AnyCaller,
    PlcTechnicianCaller,
    SessionDep,
    TechnicianCaller,
    committed,
)
from backend.api.schemas.common import Message, RowId
from backend.api.schemas.drift_checks import (
    DriftApply,
    DriftCheckCreate,
    DriftCheckPublic,
    DriftChecksPublic,
    DriftCheckSummary,
    DriftPlanPublic,
)
from backend.engine.drift_check import MAX_DRIFT_SCANS, MIN_DRIFT_SCANS
from backend.services import drift_checks as service
from backend.services.errors import NotFoundError
from backend.services.stations import get_station
from db.models import DriftCheckRow

router = APIRouter(prefix="/stations/{station}/drift-checks", tags=["drift checks"])
ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": Message},
    409: {"model": Message},
    422: {"model": Message},
}


def _check_of(session: Session, station: str, check_id: int) -> DriftCheckRow:
    station_id = get_station(session, station).id
    row = service.get_drift_check(session, check_id)
    if row.station_id != station_id:
        raise NotFoundError(f"no drift check {check_id} of station {station!r}", "drift_check")
    return row


@router.get("/plan", response_model=DriftPlanPublic, responses=ERRORS)
def plan(
    station: str,
    session: SessionDep,
    _caller: AnyCaller,
    n_scans: Annotated[int | None, Query(ge=MIN_DRIFT_SCANS, le=MAX_DRIFT_SCANS)] = None,
    seed: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
) -> DriftPlanPublic:
    """The joints to scan (in order, from the robot's home) and what they determine, for
    the robot model in force (409 naming ``station`` when there is none)."""
    return DriftPlanPublic(**service.plan(session, get_station(session, station).id, n_scans, seed))


@router.post(
    "", status_code=status.HTTP_201_CREATED, response_model=DriftCheckPublic, responses=ERRORS
)
def create(
    station: str, body: DriftCheckCreate, session: SessionDep, caller: PlcTechnicianCaller
) -> DriftCheckPublic:
    """Check the robot model in force against the spheres from these scans: stored, with
    its verdict against the limit, residuals, proposed update and whether it was applied."""
    row = service.run_drift_check(
        session,
        get_station(session, station).id,
        [scan.model_dump(mode="json", exclude_none=True) for scan in body.scans],
        caller.name,
        limit_mm=body.limit_mm,
    )
    return committed(session, DriftCheckPublic(**service.public(row)))


@router.get("", response_model=DriftChecksPublic, responses=ERRORS)
def list_checks(
    station: str,
    session: SessionDep,
    _caller: AnyCaller,
    limit: Annotated[int, Query(ge=1, le=1000)] = 200,
) -> DriftChecksPublic:
    """The station's last ``limit`` checks, oldest first: the trend against their limit."""
    rows = service.drift_checks_of(session, get_station(session, station).id, limit)
    data = [DriftCheckSummary(**service.public(r, full=False)) for r in rows]
    return DriftChecksPublic(data=data, count=len(data))


@router.get("/{check_id}", response_model=DriftCheckPublic, responses=ERRORS)
def read(
    station: str, check_id: RowId, session: SessionDep, _caller: AnyCaller
) -> DriftCheckPublic:
    """One check, whole."""
    return DriftCheckPublic(**service.public(_check_of(session, station, check_id)))


@router.post("/{check_id}/apply", response_model=DriftCheckPublic, responses=ERRORS)
def apply(
    station: str,
    check_id: RowId,
    body: DriftApply,
    session: SessionDep,
    caller: TechnicianCaller,
) -> DriftCheckPublic:
    """Put the check's update in force (audited on the robot layer and the hand-eye): 409
    naming ``drift_check`` when applied already, not plausible, or no longer of the models
    in force."""
    row = _check_of(session, station, check_id)
    service.apply_drift_update(session, row.id, caller.name, body.why)
    return committed(session, DriftCheckPublic(**service.public(row)))
