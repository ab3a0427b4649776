"""Calibration sessions: create, add sphere scans or target captures, solve, review.

The technician's wizard drives these; each solve answers the new calibrations (inactive),
which are then activated through ``/calibrations/{id}/activate``. A ``robot`` session
takes a scan plan (``/robot-plan``), robot scans (``/robot-scans``) and is solved with the
spheres' certified centre distance.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, status
from pydantic import BaseModel, Field, StrictBool, model_validator

from backend.api.deps import ReaderCaller, SessionDep, TechnicianCaller, committed
from backend.api.routes.calibrations import CalibrationPublic, calibration_public
from backend.api.schemas.common import (
    FiniteFloat,
    Message,
    Name,
    Pose,
    RowId,
    Strict,
    UtcTime,
    Vec3,
    from_row,
)
from backend.services import calibrations, sessions
from db.models import SessionInput

router = APIRouter(prefix="", tags=["calibration sessions"])
ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": Message},
    409: {"model": Message},
    422: {"model": Message},
}

Pixel = tuple[FiniteFloat, FiniteFloat]
Row3 = tuple[FiniteFloat, FiniteFloat, FiniteFloat]
Joints = tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]


class SessionCreate(Strict):
    kind: Literal["flexible", "stationary", "robot"]
    method: Literal["paper", "default"] | None = None
    sphere_radius_mm: Annotated[float, Field(gt=0, le=1000)] | None = None
    centre_side: Vec3 | None = None


class SphereScanCreate(Strict):
    """One sphere scan: the flange pose and either the stripe or the sphere centre (sensor);
    ``joints_deg``: the robot's joints there, if the cell reports them (a robot model in
    force then takes the flange pose from them)."""

    T_base_flange: Pose
    motion: Literal["translation", "rotation"]
    profile_mm: list[Row3 | None] | None = Field(default=None, max_length=100_000)
    centre_mm: Vec3 | None = None
    joints_deg: Joints | None = None

    @model_validator(mode="after")
    def _one_source(self) -> SphereScanCreate:
        if (self.profile_mm is None) == (self.centre_mm is None):
            raise ValueError("give exactly one of profile_mm and centre_mm")
        return self


class CameraView(Strict):
    """What one camera saw of its target face: an image or the hole centres (pixels);
    ``face_toward_camera``: whether the +z axis of that face points towards the camera
    (the contract's; default the station's target geometry: true)."""

    K: tuple[Row3, Row3, Row3] | None = None
    dist: tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat] | None = None
    image_base64: str | None = None
    hole_centres_px: list[Pixel] | None = Field(default=None, max_length=10_000)
    face_toward_camera: StrictBool | None = None

    @model_validator(mode="after")
    def _one_source(self) -> CameraView:
        if (self.image_base64 is None) == (self.hole_centres_px is None):
            raise ValueError("give exactly one of image_base64 and hole_centres_px")
        return self


class TargetCaptureCreate(Strict):
    """One target capture; ``joints_deg``: the robot's joints there, if the cell reports
    them (with a robot calibration in force, Eq. 23 takes the flange pose from them)."""

    sensor: Name
    T_base_flange: Pose
    joints_deg: Joints | None = None
    flex: CameraView
    stationary: CameraView


class RobotPlanRequest(Strict):
    """What to plan: how many scans, the plan's seed, the hand-eye to start from (default:
    the one in force, else the design pose)."""

    n_scans: Annotated[int, Field(ge=sessions.MIN_PLAN_SCANS, le=sessions.MAX_PLAN_SCANS)] = 60
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0
    calibration_id: Annotated[int, Field(ge=1, le=2**31 - 1)] | None = None


class RobotScanCreate(Strict):
    """One robot scan: the joints, the sphere, and either the stripe or the sphere centre
    (sensor frame, mm); ``T_base_flange``: the pose the controller reported, kept for review."""

    sphere: Name
    joints_deg: Joints
    T_base_flange: Pose | None = None
    profile_mm: list[Row3 | None] | None = Field(default=None, max_length=100_000)
    centre_mm: Vec3 | None = None

    @model_validator(mode="after")
    def _one_source(self) -> RobotScanCreate:
        if (self.profile_mm is None) == (self.centre_mm is None):
            raise ValueError("give exactly one of profile_mm and centre_mm")
        return self


class SolveRequest(Strict):
    """A robot session's solve: the certified distance of the two sphere centres, mm."""

    certified_distance_mm: Annotated[float, Field(gt=0, le=100_000)] | None = None


class InputPublic(BaseModel):
    id: int
    kind: str
    sensor_id: int | None
    created_at: UtcTime
    body: dict[str, Any]


class RobotPlanPublic(BaseModel):
    """A robot scan plan: per scan the joints, the sphere and the nominal flange pose;
    the identification Jacobian's condition number and noise amplification, and the
    flange position error to expect (mm) after the identification."""

    input_id: int
    n_scans: int
    seed: int
    hand_eye_calibration_id: int | None
    T_flange_sensor0: list[list[float]]
    plan: dict[str, Any]


class SessionPublic(BaseModel):
    id: int
    kind: str
    params: dict[str, Any]
    created_by: str
    created_at: UtcTime
    inputs: list[InputPublic]
    calibrations: list[CalibrationPublic]


def _input(item: SessionInput) -> InputPublic:
    return from_row(InputPublic, item)


def _session_public(session: Any, session_id: int) -> SessionPublic:
    run = sessions.get_session(session, session_id)
    return from_row(
        SessionPublic,
        run,
        inputs=[_input(i) for i in sessions.inputs_of(session, run.id)],
        calibrations=[
            calibration_public(c, calibrations.active_calibration_id(session, c.sensor_id))
            for c in sessions.calibrations_of(session, run.id, with_inputs=True)
        ],
    )


@router.post(
    "/stations/{station}/calibration-sessions",
    status_code=status.HTTP_201_CREATED,
    response_model=SessionPublic,
    responses=ERRORS,
)
def create(
    station: Name, body: SessionCreate, session: SessionDep, caller: TechnicianCaller
) -> SessionPublic:
    """Start a hand-eye (``flexible``), a stationary-sensor (``stationary``) or a robot
    (``robot``: the robot's kinematic errors with the hand-eye) session."""
    params = body.model_dump(exclude={"kind"}, exclude_none=True)
    run = sessions.create_session(session, station, body.kind, params, caller.name)
    return committed(session, _session_public(session, run.id))


@router.post(
    "/calibration-sessions/{session_id}/sphere-scans",
    status_code=status.HTTP_201_CREATED,
    response_model=InputPublic,
    responses=ERRORS,
)
def add_scan(
    session_id: RowId, body: SphereScanCreate, session: SessionDep, _caller: TechnicianCaller
) -> InputPublic:
    """Add one sphere scan to a ``flexible`` session."""
    item = sessions.add_input(
        session, session_id, "sphere_scan", body.model_dump(mode="json", exclude_none=True), None
    )
    return committed(session, _input(item))


@router.post(
    "/calibration-sessions/{session_id}/target-captures",
    status_code=status.HTTP_201_CREATED,
    response_model=InputPublic,
    responses=ERRORS,
)
def add_capture(
    session_id: RowId, body: TargetCaptureCreate, session: SessionDep, _caller: TechnicianCaller
) -> InputPublic:
    """Add one target capture for a stationary sensor to a ``stationary`` session."""
    document = body.model_dump(mode="json", exclude_none=True, exclude={"sensor"})
    item = sessions.add_input(session, session_id, "target_capture", document, body.sensor)
    return committed(session, _input(item))


@router.post(
    "/calibration-sessions/{session_id}/robot-plan",
    status_code=status.HTTP_201_CREATED,
    response_model=RobotPlanPublic,
    responses=ERRORS,
)
def robot_plan(
    session_id: RowId, body: RobotPlanRequest, session: SessionDep, _caller: TechnicianCaller
) -> RobotPlanPublic:
    """Plan a ``robot`` session's scans (kept with the session): joints per scan over both
    spheres, the condition number and the expected flange accuracy, before any scan."""
    item = sessions.plan_robot_scans(
        session, session_id, body.n_scans, body.seed, body.calibration_id
    )
    return committed(session, RobotPlanPublic(input_id=item.id, **item.body))


@router.post(
    "/calibration-sessions/{session_id}/robot-scans",
    status_code=status.HTTP_201_CREATED,
    response_model=InputPublic,
    responses=ERRORS,
)
def add_robot_scan(
    session_id: RowId, body: RobotScanCreate, session: SessionDep, _caller: TechnicianCaller
) -> InputPublic:
    """Add one robot scan to a ``robot`` session (a stripe is fitted here: 422 naming
    ``profile_mm`` if it gives no sphere centre)."""
    item = sessions.add_robot_scan(
        session, session_id, body.model_dump(mode="json", exclude_none=True)
    )
    return committed(session, _input(item))


@router.post(
    "/calibration-sessions/{session_id}/solve",
    status_code=status.HTTP_201_CREATED,
    response_model=list[CalibrationPublic],
    responses=ERRORS,
)
def solve(
    session_id: RowId,
    session: SessionDep,
    caller: TechnicianCaller,
    body: SolveRequest | None = None,
) -> list[CalibrationPublic]:
    """Solve the session: new calibrations (not active until activated). A ``robot``
    session needs ``{"certified_distance_mm"}``; it makes a ``robot`` calibration of the
    flexible sensor (the jointly identified hand-eye with the robot's kinematic errors)."""
    distance = None if body is None else body.certified_distance_mm
    made = sessions.solve_session(session, session_id, caller.name, distance)
    return committed(session, [calibration_public(c, None) for c in made])


@router.get("/calibration-sessions/{session_id}", response_model=SessionPublic, responses=ERRORS)
def review(session_id: RowId, session: SessionDep, _caller: ReaderCaller) -> SessionPublic:
    """A session's parameters, inputs and the calibrations its solves made."""
    return _session_public(session, session_id)
