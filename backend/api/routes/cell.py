"""The cell: its state for the 3D view, robot moves, captures and plans (``/cell``).

The technician's wizard drives the robot and the sensors only through these routes
(:mod:`backend.services.cell`). Moving, capturing, planning and switching between the
simulated cell and a replayed recording (offline mode) admit technicians and admins; the
state may be read by any key, and without one, so a screen without a key still shows
the cell (read-only). A target capture (``/target-drafts``) is kept in the cell as a
draft: the stationary preview is solved from the drafts, and the drafts are added to a
stationary session, from what the cell holds. Nothing here writes calibrations: those go
through ``/calibration-sessions``.

The cell is one per server: the app's own :class:`~backend.services.cell.CellService`, or,
when ``hvi serve`` runs several workers (``Settings.cell_address`` set), a proxy of the one
its cell process holds (:mod:`backend.services.cell_host`); while that process does not
answer, every route here answers 503 with ``Retry-After``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Coroutine
from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response, Security
from fastapi import Path as PathParam
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, Field

from backend.api.deps import READERS, SessionDep, TechnicianCaller, caller, committed
from backend.api.errors import RETRY_AFTER_S
from backend.api.schemas.common import FiniteFloat, Message, Name, Pose, Strict
from backend.engine.errors import InputError
from backend.engine.frames import as_nested_list, parse_pose
from backend.services import sessions
from backend.services.cell import (
    MAX_EXTRA_SCANS,
    MAX_ROBOT_SCANS,
    MAX_TARGET_DRAFTS,
    Cell,
    CellService,
)
from backend.services.cell_host import CellProxy, CellUnavailableError, connect_cell
from backend.settings import Settings


class _CellRoute(APIRoute):
    """A cell route: a cell process that does not answer is 503 with ``Retry-After``."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route(request: Request) -> Response:
            try:
                return await handler(request)
            except CellUnavailableError as exc:
                # The next call connects again: to the cell process ``serve`` restarts.
                with _cell_lock:
                    if isinstance(getattr(request.app.state, "cell", None), CellProxy):
                        request.app.state.cell = None
                return JSONResponse(
                    exc.as_json(), status_code=503, headers={"Retry-After": RETRY_AFTER_S}
                )

        return route


router = APIRouter(prefix="/cell", tags=["cell"], route_class=_CellRoute)
ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": Message},
    409: {"model": Message},
    422: {"model": Message},
    503: {"model": Message},
}
Joints = tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]

_cell_lock = threading.Lock()
_optional_key = APIKeyHeader(name="X-API-Key", auto_error=False, scheme_name="ApiKey")
_optional_bearer = HTTPBearer(auto_error=False, scheme_name="Bearer")
_any_key = caller(*READERS, "plc")


def cell_of(request: Request) -> Cell:
    """The app's cell (``app.state.cell``) unless set before: a proxy of the cell process's
    when ``Settings.cell_address`` is set, else the simulated paper cell of this process
    (by the simulator the app factory chose, ``app.state.simulator``)."""
    state = request.app.state
    with _cell_lock:
        if getattr(state, "cell", None) is None:
            settings: Settings = state.settings
            state.cell = (
                connect_cell(settings.cell_address, settings.cell_authkey.get_secret_value())
                if settings.cell_address
                else CellService.simulated(state.simulator)
            )
    cell: Cell = state.cell
    return cell


def _optional_reader(
    request: Request,
    api_key: Annotated[str | None, Security(_optional_key)],
    bearer: Annotated[HTTPAuthorizationCredentials | None, Security(_optional_bearer)],
) -> None:
    """No key is fine; a key given must be a valid one (401 otherwise)."""
    if api_key or bearer is not None:
        _any_key(request, api_key, bearer)


class Connected(BaseModel):
    station: str
    mode: str
    imported: bool


class MoveRequest(Strict):
    T_base_flange: Pose


class Moved(BaseModel):
    T_base_flange: list[list[float]]
    joints_deg: list[float]
    moves: int


class CaptureRequest(Strict):
    sensor: Name
    sphere: Name | None = None


class SimulatedRequest(Strict):
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0


class RobotScansRequest(Strict):
    """A robot scan plan to run: per scan the joints (deg) and the sphere it looks at
    (``plan.joints_deg`` and ``plan.spheres`` of a robot session's ``/robot-plan``)."""

    joints_deg: list[Joints] = Field(min_length=1, max_length=MAX_ROBOT_SCANS)
    spheres: list[Name] = Field(min_length=1, max_length=MAX_ROBOT_SCANS)


class RobotScansStarted(BaseModel):
    run: int
    total: int


class TargetDraftRequest(Strict):
    sensor: Name


DraftIds = list[Annotated[int, Field(ge=1, le=2**31 - 1)]]


class PreviewRequest(Strict):
    """Target drafts to solve (Eq. 23) with hand-eye calibration ``calibration_id`` (one of
    the flexible sensor's, e.g. the new one a flexible or robot session solved)."""

    calibration_id: Annotated[int, Field(ge=1, le=2**31 - 1)]
    drafts: DraftIds = Field(min_length=1, max_length=MAX_TARGET_DRAFTS)


class RecordRequest(Strict):
    """Target drafts to add to ``stationary`` calibration session ``session_id``."""

    session_id: Annotated[int, Field(ge=1, le=2**31 - 1)]
    drafts: DraftIds = Field(min_length=1, max_length=MAX_TARGET_DRAFTS)


class Recorded(BaseModel):
    input_ids: list[int]


def _draft_captures(cell: Cell, ids: list[int], images: bool) -> list[dict[str, Any]]:
    """The target-capture bodies of drafts ``ids`` (errors name ``drafts[i]``)."""
    captures = []
    for i, draft in enumerate(cell.target_drafts(ids)):
        try:
            captures.append(draft.capture(images))
        except InputError as exc:
            raise InputError(exc.message, f"drafts[{i}].{exc.field}") from exc
    return captures


class Mode(BaseModel):
    station: str
    mode: str
    steps: int | None = None


@router.get("/state", responses=ERRORS)
def state(request: Request, _key: Annotated[None, Security(_optional_reader)]) -> dict[str, Any]:
    """The cell as the 3D view draws it: robot joints, link frames and reported flange
    pose, sensors (design poses, cameras, laser planes), spheres, target, panel, points."""
    return cell_of(request).state()


@router.post("/connect", response_model=Connected, responses=ERRORS)
def connect(request: Request, session: SessionDep, _caller: TechnicianCaller) -> Connected:
    """The wizard's start: the cell's station is imported into the store if missing."""
    cell = cell_of(request)
    imported = cell.ensure_station(session)
    session.commit()
    return Connected(station=cell.station.name, mode=cell.mode, imported=imported)


@router.post("/move", response_model=Moved, responses=ERRORS)
def move(request: Request, body: MoveRequest, _caller: TechnicianCaller) -> Moved:
    """Move the robot's flange to ``T_base_flange``; answers the pose the controller
    reports (422 naming ``T_base_flange`` when the pose is out of reach)."""
    cell = cell_of(request)
    reported = cell.move(parse_pose(body.model_dump()["T_base_flange"], "T_base_flange"))
    answer = cell.state()["robot"]
    return Moved(
        T_base_flange=as_nested_list(reported), joints_deg=answer["joints_deg"], moves=cell.moves
    )


@router.post("/capture/profile", responses=ERRORS)
def capture_profile(
    request: Request, body: CaptureRequest, _caller: TechnicianCaller
) -> dict[str, Any]:
    """A laser stripe from ``sensor`` where the robot is, with its sphere fit (circle,
    centre in the sensor frame, RMS), whether the scan should be retaken (``bad``), how the
    hand-eye's default uses it (``use``: ``"centre"``, ``"in-plane centre"`` for a stripe
    near the sphere's equator, ``null`` when bad) and the ``advice`` (retake first)."""
    return cell_of(request).capture_profile(body.sensor, body.sphere, in_plane=True)


@router.post("/capture/image", responses=ERRORS)
def capture_image(
    request: Request, body: CaptureRequest, _caller: TechnicianCaller
) -> dict[str, Any]:
    """An image from ``sensor``'s camera (PNG, base64) with the target's holes found in it
    and the reprojection error of the face's pose."""
    return cell_of(request).capture_image(body.sensor)


@router.post("/target-drafts", status_code=201, responses=ERRORS)
def capture_target(
    request: Request, body: TargetDraftRequest, _caller: TechnicianCaller
) -> dict[str, Any]:
    """A target capture for stationary ``sensor`` where the robot is: both cameras' images
    (the flexible camera's front face, then ``sensor``'s back face, as
    ``/capture/image`` answers them), kept in the cell as a draft whose id (``draft``)
    the preview and the session take, so the images need not be sent back."""
    return cell_of(request).capture_target(body.sensor)


@router.post("/target-drafts/preview", responses=ERRORS)
def preview_targets(
    request: Request, body: PreviewRequest, session: SessionDep, _caller: TechnicianCaller
) -> list[dict[str, Any]]:
    """Each draft's stationary sensor solved (Eq. 23) with hand-eye ``calibration_id`` from
    the hole centres the cell found, as a stationary session would (the corrected flange
    pose with a robot calibration): per draft the solve's answer with ``draft``, ``sensor``
    and the ``T_base_flange`` it took. Stores nothing; 404 naming ``drafts[i]`` for a draft
    the cell no longer keeps."""
    cell = cell_of(request)
    captures = _draft_captures(cell, body.drafts, images=False)
    answers = sessions.preview_stationary(
        session, cell.station.name, body.calibration_id, captures, "drafts"
    )
    return [
        {"draft": draft, "sensor": capture["sensor"], **answer}
        for draft, capture, answer in zip(body.drafts, captures, answers, strict=True)
    ]


@router.post("/target-drafts/record", status_code=201, response_model=Recorded, responses=ERRORS)
def record_targets(
    request: Request, body: RecordRequest, session: SessionDep, _caller: TechnicianCaller
) -> Recorded:
    """Add the drafts, with their images, to a ``stationary`` calibration session as its
    target captures (as ``/calibration-sessions/{id}/target-captures`` would), in order."""
    captures = _draft_captures(cell_of(request), body.drafts, images=True)
    added = sessions.add_target_captures(session, body.session_id, captures)
    return committed(session, Recorded(input_ids=[item.id for item in added]))


@router.get("/scan-plan", responses=ERRORS)
def scan_plan(
    request: Request,
    _caller: TechnicianCaller,
    sphere: Annotated[str | None, Query(max_length=100)] = None,
    extra: Annotated[int, Query(ge=0, le=MAX_EXTRA_SCANS)] = 0,
) -> dict[str, Any]:
    """The sphere scans to take: the taught 4 translation and 6 pose-changing scans, and
    ``extra`` more (shifted repeats of them)."""
    return cell_of(request).scan_plan(sphere, extra)


@router.get("/target-plan", responses=ERRORS)
def target_plan(request: Request, _caller: TechnicianCaller) -> dict[str, Any]:
    """Per stationary sensor, the flange pose that holds the target in its view."""
    return cell_of(request).target_plan()


@router.post("/robot-scans", status_code=202, response_model=RobotScansStarted, responses=ERRORS)
def start_robot_scans(
    request: Request, body: RobotScansRequest, _caller: TechnicianCaller
) -> RobotScansStarted:
    """Run a robot scan plan on the cell in the background (one move to each joint set,
    one stripe fitted to its sphere); read the progress at ``/cell/robot-scans/{run}``.
    409 while a run is going on (the robot takes no other move meanwhile)."""
    run = cell_of(request).start_robot_scans(body.joints_deg, body.spheres)
    return RobotScansStarted(run=run.id, total=run.total)


@router.get("/robot-scans/{run}", responses=ERRORS)
def robot_scans(
    request: Request,
    run: Annotated[int, PathParam(ge=1, le=2**31 - 1)],
    _caller: TechnicianCaller,
    since: Annotated[int, Query(ge=0, le=MAX_ROBOT_SCANS)] = 0,
) -> dict[str, Any]:
    """A robot scan run's progress (``done`` of ``total``, ``bad``, ``finished``,
    ``error``) and its scans from index ``since`` on: sphere, reported joints and flange
    pose, stripe, sphere fit (``fit.centre_mm`` in the sensor frame), ``bad``/``problem``."""
    return cell_of(request).robot_scan_progress(run, since)


@router.post("/offline", response_model=Mode, responses={**ERRORS, 413: {"model": Message}})
async def offline(request: Request, _caller: TechnicianCaller) -> Mode:
    """Replay a recording made on a real cell (the body: a zip of the recorded folder,
    ``Content-Type: application/zip``, layout in ``backend/station/file_driver.py``)
    instead of the simulated cell."""
    cell = cell_of(request)
    steps = await run_in_threadpool(cell.use_recording, await request.body())
    return Mode(station=cell.station.name, mode=cell.mode, steps=steps)


@router.post("/simulated", response_model=Mode, responses=ERRORS)
def simulated(request: Request, body: SimulatedRequest, _caller: TechnicianCaller) -> Mode:
    """Go back to the simulated cell (drawn from ``seed``)."""
    cell = cell_of(request)
    cell.use_simulated(body.seed)
    return Mode(station=cell.station.name, mode=cell.mode)
