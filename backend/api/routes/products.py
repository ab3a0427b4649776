"""Products: the PLC bridge posts one product's raw readings; people read the results.

``POST /products/{serial}/measurements`` is idempotent: send an ``Idempotency-Key`` (one
per product cycle); a retry with the same key and body answers the stored result (header
``Idempotent-Replayed: true``); the same key, or the same (station, serial, cycle), with
another body is 409.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import APIRouter, Header, Path, Response, status
from pydantic import BaseModel, Field
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from backend.api.deps import PlcCaller, ReaderCaller, SessionDep
from backend.api.schemas.common import FiniteFloat, Message, Name, Pose, Strict, Vec3
from backend.services import inspection
from backend.services.errors import NotFoundError
from backend.services.stations import get_station
from db.models import Product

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
    T_work_base: list[list[float]]
    points: list[PointJudgement]


@router.post(
    "/{serial}/measurements",
    status_code=status.HTTP_201_CREATED,
    response_model=ProductPublic,
    responses={
        404: {"model": Message},
        409: {"model": Message},
        413: {"model": Message},
        422: {"model": Message},
        503: {"model": Message},
    },
)
def post_measurements(
    serial: Serial,
    body: MeasurementsCreate,
    session: SessionDep,
    response: Response,
    _caller: PlcCaller,
    idempotency_key: IdempotencyKey = None,
) -> dict[str, Any]:
    """Inspect one product: unify (Eq. 1-2), 3-2-1 frame, compensate (Eq. 25), judge, store."""
    readings = [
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
    ]
    document = body.model_dump(mode="json")
    for reading in document["readings"]:
        if reading["joints_deg"] is None:
            del reading["joints_deg"]  # a body without joints hashes as it did before them
    for attempt in range(2):
        try:
            with inspection.writing(session):
                answer = inspection.ingest_product(
                    session,
                    body.station,
                    serial,
                    body.cycle,
                    body.measured_at,
                    readings,
                    document,
                    idempotency_key,
                )
                session.commit()
            break
        except IntegrityError:
            # A concurrent retry stored the product first: answer from it.
            session.rollback()
            if attempt == 1:
                raise
    if answer.replayed:
        response.headers["Idempotent-Replayed"] = "true"
    return answer.body  # validated once, by the response model


@router.get("/{serial}", response_model=list[ProductPublic], responses={404: {"model": Message}})
def read_product(
    serial: Serial, station: Name, session: SessionDep, _caller: ReaderCaller
) -> list[ProductPublic]:
    """Every stored cycle of a serial on ``station``, oldest first."""
    st = get_station(session, station)
    products = session.scalars(
        select(Product)
        .where(Product.station_id == st.id, Product.serial == serial)
        .order_by(Product.cycle)
    ).all()
    if not products:
        raise NotFoundError(f"no product {serial!r} on station {station!r}", "serial")
    return [
        ProductPublic.model_validate(inspection.product_answer(session, p, st)) for p in products
    ]
