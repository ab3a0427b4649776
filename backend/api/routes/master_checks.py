"""Master-part checks of a station's stationary sensors (``docs/robot_calibration.md``,
Master-part check).

The technician records the master's reference right after commissioning
(``POST .../master-checks/reference``); the PLC bridge (or the technician) posts a check's
loads of the master at shift start, and the check comes back with each stationary sensor's
motion, the verdict against the limit, the update it proposes and whether that was put in
force (the station's ``master_check.auto_apply``); a technician applies a proposed update
(``.../apply``).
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
from backend.api.schemas.master_checks import (
    MasterApply,
    MasterCheckCreate,
    MasterCheckPublic,
    MasterChecksPublic,
    MasterCheckSummary,
    MasterReferenceCreate,
    MasterReferencePublic,
)
from backend.services import master_checks as service
from backend.services.errors import NotFoundError
from backend.services.stations import get_station
from db.models import MasterCheckRow

router = APIRouter(prefix="/stations/{station}/master-checks", tags=["master checks"])
ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": Message},
    409: {"model": Message},
    422: {"model": Message},
}


def _loads(body: MasterReferenceCreate | MasterCheckCreate) -> list[dict[str, Any]]:
    return [load.model_dump(mode="json", exclude_none=True) for load in body.loads]


def _check_of(session: Session, station: str, check_id: int) -> MasterCheckRow:
    station_id = get_station(session, station).id
    row = service.get_master_check(session, check_id)
    if row.station_id != station_id:
        raise NotFoundError(f"no master check {check_id} of station {station!r}", "master_check")
    return row


@router.post(
    "/reference",
    status_code=status.HTTP_201_CREATED,
    response_model=MasterReferencePublic,
    responses=ERRORS,
)
def record_reference(
    station: str, body: MasterReferenceCreate, session: SessionDep, caller: TechnicianCaller
) -> MasterReferencePublic:
    """Record the master's reference from these loads (base frame, through the
    calibrations in force); later checks compare against it."""
    row = service.record_reference(
        session, get_station(session, station).id, _loads(body), caller.name, body.why, body.serial
    )
    return committed(session, MasterReferencePublic(**service.public_reference(row)))


@router.get("/reference", response_model=MasterReferencePublic, responses=ERRORS)
def read_reference(station: str, session: SessionDep, _caller: AnyCaller) -> MasterReferencePublic:
    """The reference the checks compare against (404 naming ``master_reference``: none)."""
    row = service.reference_in_force(session, get_station(session, station).id)
    if row is None:
        raise NotFoundError(f"station {station!r} has no master reference", "master_reference")
    return MasterReferencePublic(**service.public_reference(row))


@router.post(
    "", status_code=status.HTTP_201_CREATED, response_model=MasterCheckPublic, responses=ERRORS
)
def create(
    station: str, body: MasterCheckCreate, session: SessionDep, caller: PlcTechnicianCaller
) -> MasterCheckPublic:
    """Check the stationary sensors against the reference from these loads: stored, with
    each sensor's motion, the verdict against the limit, the proposed update and whether
    it was applied."""
    row = service.run_master_check(
        session, get_station(session, station).id, _loads(body), caller.name, limit_mm=body.limit_mm
    )
    return committed(session, MasterCheckPublic(**service.public(row)))


@router.get("", response_model=MasterChecksPublic, responses=ERRORS)
def list_checks(
    station: str,
    session: SessionDep,
    _caller: AnyCaller,
    limit: Annotated[int, Query(ge=1, le=1000)] = 200,
) -> MasterChecksPublic:
    """The station's last ``limit`` checks, oldest first: the trend against their limit."""
    rows = service.master_checks_of(session, get_station(session, station).id, limit)
    data = [MasterCheckSummary(**service.public(r, full=False)) for r in rows]
    return MasterChecksPublic(data=data, count=len(data))


@router.get("/{check_id}", response_model=MasterCheckPublic, responses=ERRORS)
def read(
    station: str, check_id: RowId, session: SessionDep, _caller: AnyCaller
) -> MasterCheckPublic:
    """One check, whole."""
    return MasterCheckPublic(**service.public(_check_of(session, station, check_id)))


@router.post("/{check_id}/apply", response_model=MasterCheckPublic, responses=ERRORS)
def apply(
    station: str,
    check_id: RowId,
    body: MasterApply,
    session: SessionDep,
    caller: TechnicianCaller,
) -> MasterCheckPublic:
    """Put the check's update in force (a stationary calibration per sensor, audited): 409
    naming ``master_check`` when applied already, nothing proposed, or a sensor's
    calibration in force is no longer the one checked."""
    row = _check_of(session, station, check_id)
    service.apply_master_update(session, row.id, caller.name, body.why)
    return committed(session, MasterCheckPublic(**service.public(row)))
