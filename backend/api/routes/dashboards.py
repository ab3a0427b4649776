"""Dashboards for the quality engineer, aggregated in SQL over a time range (UTC)."""

from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from fastapi import APIRouter, Query
from pydantic import BaseModel

from backend.api.deps import ReaderCaller, SessionDep
from backend.api.schemas.common import Message, Name
from backend.services import dashboards as service

router = APIRouter(prefix="/dashboards", tags=["dashboards"])
ERRORS: dict[int | str, dict[str, Any]] = {404: {"model": Message}, 422: {"model": Message}}


class AxisStatistics(BaseModel):
    axis: str
    mean_deviation_mm: float | None
    std_mm: float | None
    min_mm: float | None
    max_mm: float | None
    tolerance_mm: float
    cp: float | None
    cpk: float | None


class PointStatistics(BaseModel):
    point: str
    n: int
    nok: int
    axes: list[AxisStatistics]


class PointsPublic(BaseModel):
    data: list[PointStatistics]
    count: int


class VectorCorrelation(BaseModel):
    point: str
    axis: str
    n: int
    mean_deviation_mm: float
    correlation: float | None
    lilliefors_n: int
    lilliefors_d: float | None
    lilliefors_p: float | None


class Bin(BaseModel):
    count: int
    rate: float
    range_mm: list[float | None] | None = None
    range: list[float | None] | None = None


class CorrelationPublic(BaseModel):
    products: int
    per_vector: list[VectorCorrelation]
    deviation_bins: list[Bin]
    correlation_bins: list[Bin]


class TrendBucket(BaseModel):
    start: str
    n: int
    nok: int
    mean_deviation_mm: list[float]


class TrendPublic(BaseModel):
    point: str
    bucket: str
    data: list[TrendBucket]


Start = Query(default=None, description="From this time (inclusive, ISO 8601).")
End = Query(default=None, description="Up to this time (exclusive, ISO 8601).")


@router.get("/{station}/points", response_model=PointsPublic, responses=ERRORS)
def points(
    station: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    start: datetime | None = Start,
    end: datetime | None = End,
) -> PointsPublic:
    """Per point and axis: deviation from nominal, NOK count, Cp/Cpk against tolerance."""
    data = service.point_statistics(session, station, start, end)
    return PointsPublic(data=[PointStatistics.model_validate(d) for d in data], count=len(data))


@router.get("/{station}/correlation", response_model=CorrelationPublic, responses=ERRORS)
def correlation(
    station: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    start: datetime | None = Start,
    end: datetime | None = End,
) -> CorrelationPublic:
    """Hybrid against CMM per vector (Eq. 26 r, Lilliefors p) and the paper's Table 1 bins."""
    result = service.correlation(session, station, start, end)
    return CorrelationPublic.model_validate(result.__dict__)


@router.get("/{station}/trend", response_model=TrendPublic, responses=ERRORS)
def trend(
    station: Name,
    point: Name,
    session: SessionDep,
    _caller: ReaderCaller,
    bucket: Literal["hour", "day"] = "day",
    start: datetime | None = Start,
    end: datetime | None = End,
) -> TrendPublic:
    """One point's mean deviation and NOK count per hour or day."""
    data = service.trend(session, station, point, start, end, bucket)
    return TrendPublic(
        point=point, bucket=bucket, data=[TrendBucket.model_validate(d) for d in data]
    )
