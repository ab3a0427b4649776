"""Products: the PLC bridge posts one product's raw readings; people read the results.

``POST /products/{serial}/measurements`` is idempotent: send an ``Idempotency-Key`` (one
per product cycle); a retry with the same key and body answers the stored result (header
``Idempotent-Replayed: true``); the same key, or the same (station, serial, cycle), with
another body is 409.
"""

from __future__ import annotations

import email.message
import functools
import json
from datetime import datetime
from typing import Annotated, Any

import anyio
import anyio.to_thread
import msgspec
from fastapi import APIRouter, Depends, Header, Path, Request, Response, status
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.constants import REF_PREFIX
from fastapi.openapi.models import OpenAPI
from pydantic import BaseModel, Field, ValidationError
from pydantic.json_schema import models_json_schema
from sqlalchemy.orm import Session, sessionmaker

from backend.api.deps import KeyCheck, PlcKey, ReaderCaller, SessionDep
from backend.api.schemas.common import FiniteFloat, Message, Name, Pose, Strict, Vec3
from backend.services import inspection

router = APIRouter(prefix="/products", tags=["products"])

Joints = tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]
Serial = Annotated[str, Path(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9._:-]+$")]
IdempotencyKey = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=200,
        pattern=r"^[\x21-\x7e]+$",
        description="One key per product cycle; a retry sends the same key.",
    ),
]


class PointReadingCreate(Strict):
    """One point's reading: the sensor's measured point, in that sensor's frame (mm)."""

    point: Name
    sensor: Name | None = Field(
        default=None, description="The sensor that took it (checked against the station)."
    )
    p_sensor_mm: Vec3
    T_base_flange: Pose | None = Field(
        default=None,
        description="Flange pose at the reading (flexible-sensor points only): 4x4 or xyzabc.",
    )
    joints_deg: Joints | None = Field(
        default=None,
        description="The robot's joints A1-A6 at the reading (deg; flexible-sensor points, "
        "optional): with a robot calibration in force the flange pose is computed from them "
        "instead of from the nominal inverse kinematics of T_base_flange.",
    )


class MeasurementsCreate(Strict):
    """One product cycle's raw readings, every feature point of the station once."""

    station: Name
    cycle: int = Field(ge=0, le=2**31 - 1)
    measured_at: datetime | None = None
    readings: list[PointReadingCreate] = Field(min_length=1, max_length=10_000)


class PointJudgement(BaseModel):
    point: str
    ok: bool
    work_mm: list[float]
    compensated_mm: list[float]
    deviation_mm: list[float]
    tolerance_mm: list[float]


class ProductPublic(BaseModel):
    product_id: int
    station: str
    serial: str
    cycle: int
    measured_at: str
    ok: bool
    calibration_ids: dict[str, int]
    offset_set_id: int | None
    #: The robot model in force when the product was judged (``None``: the nominal robot).
    robot_model_id: int | None = None
    T_work_base: list[list[float]]
    points: list[PointJudgement]


async def _raw_body(request: Request) -> bytes:
    """The request's body as sent (bytes): the route validates it in one pass."""
    return await request.body()


def _is_json(content_type: str | None) -> bool:
    """FastAPI's rule for a JSON body: ``application/json`` or ``application/*+json``."""
    if not content_type:
        return False
    message = email.message.Message()
    message["content-type"] = content_type
    subtype = message.get_content_subtype()
    return message.get_content_maintype() == "application" and (
        subtype == "json" or subtype.endswith("+json")
    )


def parse_measurements(raw: bytes, content_type: str | None) -> MeasurementsCreate:
    """The body, validated as FastAPI validates a ``MeasurementsCreate`` body (the same
    422s, each naming its field under ``body``), but from the raw bytes in one pass
    (``model_validate_json``) instead of ``json.loads`` and then ``model_validate``."""
    if not raw:
        raise RequestValidationError(
            [{"type": "missing", "loc": ("body",), "msg": "Field required", "input": None}]
        )
    try:
        if _is_json(content_type):
            return MeasurementsCreate.model_validate_json(raw)
        return MeasurementsCreate.model_validate(raw)  # refused, as FastAPI refuses it
    except ValidationError as exc:
        if exc.errors()[0]["type"] == "json_invalid":
            try:
                json.loads(raw)
            except ValueError as bad:  # FastAPI's answer: the position of the fault
                where = bad.pos if isinstance(bad, json.JSONDecodeError) else 0
                raise RequestValidationError(
                    [{"type": "json_invalid", "loc": ("body", where), "msg": "JSON decode error"}]
                ) from None
        raise RequestValidationError(
            [{**e, "loc": ("body", *e["loc"])} for e in exc.errors(include_url=False)]
        ) from None


_ENCODER = msgspec.json.Encoder()


async def post_measurements(
    serial: Serial,
    raw: Annotated[bytes, Depends(_raw_body)],
    request: Request,
    check: PlcKey,
    idempotency_key: IdempotencyKey = None,
) -> Response:
    """Inspect one product: unify (Eq. 1-2), 3-2-1 frame, compensate (Eq. 25), judge, store."""
    # Everything that touches the store (the key's check, the inspection, the commit)
    # runs in one hop to a worker thread, in one session: one hand-off between the event
    # loop and the threads a product, instead of one for each dependency.
    work = functools.partial(
        _post_measurements,
        request.app.state.sessionmaker,
        check,
        serial,
        raw,
        request.headers.get("content-type"),
        idempotency_key,
    )
    return await anyio.to_thread.run_sync(work, limiter=_ingest_limiter(request))


#: Ingests one server process runs at once, by store (others: anyio's default, 40).
#: SQLite lets one writer in at a time, so a second ingest thread of a process only
#: contends for the process's GIL and lengthens the writer's turn every process waits
#: for (docs/api.md, "How ingest stays fast").
INGEST_THREADS = {"sqlite": 1}


def _ingest_limiter(request: Request) -> anyio.CapacityLimiter | None:
    """The app's limiter of concurrent ingests (made at the first ingest, on the loop)."""
    state = request.app.state
    if not hasattr(state, "ingest_limiter"):
        threads = INGEST_THREADS.get(state.engine.dialect.name)
        state.ingest_limiter = None if threads is None else anyio.CapacityLimiter(threads)
    limiter: anyio.CapacityLimiter | None = state.ingest_limiter
    return limiter


def _post_measurements(
    factory: sessionmaker[Session],
    check: KeyCheck,
    serial: str,
    raw: bytes,
    content_type: str | None,
    idempotency_key: str | None,
) -> Response:
    with factory() as session:
        check.authorize(session)  # 401/403 before the body is looked at, as for any route
        body = parse_measurements(raw, content_type)
        post = inspection.ProductPost(
            station=body.station,
            serial=serial,
            cycle=body.cycle,
            measured_at=body.measured_at,
            readings=[
                inspection.Reading(
                    point=r.point,
                    sensor=r.sensor,
                    p_sensor_mm=r.p_sensor_mm,
                    T_base_flange=(
                        r.T_base_flange.model_dump()
                        if isinstance(r.T_base_flange, BaseModel)
                        else r.T_base_flange
                    ),
                    joints_deg=r.joints_deg,
                )
                for r in body.readings
            ],
            body=body.model_dump(mode="json"),
            idempotency_key=idempotency_key,
        )
        answer = inspection.record_product(session, post)
    # The answer, a ``ProductPublic``, is plain ints, floats, strings and lists: encoded
    # once by msgspec.
    return Response(
        _ENCODER.encode(answer.body),
        status_code=status.HTTP_201_CREATED,
        media_type="application/json",
        headers={"Idempotent-Replayed": "true"} if answer.replayed else None,
    )


#: The request body as a ``body: MeasurementsCreate`` parameter would document it; the
#: schemas it refers to are added to the document by :func:`document_request_bodies`.
_MEASUREMENTS_BODY = {
    "content": {"application/json": {"schema": {"$ref": f"{REF_PREFIX}MeasurementsCreate"}}},
    "required": True,
}


def document_request_bodies(document: dict[str, Any]) -> dict[str, Any]:
    """An OpenAPI ``document`` with the schemas of the bodies this router's routes read
    themselves (``MeasurementsCreate`` and the models it nests) added, as FastAPI writes
    them for a body parameter (through its ``OpenAPI`` model); the app factory calls it
    when it makes its document."""
    _, top = models_json_schema(
        [(MeasurementsCreate, "validation")], ref_template=f"{REF_PREFIX}{{model}}"
    )
    components = document.setdefault("components", {})
    schemas = {**components.get("schemas", {}), **top["$defs"]}
    components["schemas"] = dict(sorted(schemas.items()))
    written: dict[str, Any] = jsonable_encoder(
        OpenAPI(**document), by_alias=True, exclude_none=True
    )
    return written


router.add_api_route(
    "/{serial}/measurements",
    post_measurements,
    methods=["POST"],
    status_code=status.HTTP_201_CREATED,
    response_model=ProductPublic,
    responses={
        404: {"model": Message},
        409: {"model": Message},
        413: {"model": Message},
        422: {"model": Message},
        503: {"model": Message},
    },
    openapi_extra={"requestBody": _MEASUREMENTS_BODY},
)


@router.get("/{serial}", response_model=list[ProductPublic], responses={404: {"model": Message}})
def read_product(
    serial: Serial, station: Name, session: SessionDep, _caller: ReaderCaller
) -> list[ProductPublic]:
    """Every stored cycle of a serial on ``station``, oldest first."""
    return [
        ProductPublic.model_validate(answer)
        for answer in inspection.products_of(session, station, serial)
    ]
