"""Schemas of the MSA studies (``/stations/{station}/msa-studies``)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field

from backend.api.schemas.common import Coordinate, Name, Strict, Text, UtcTime, Vec3

ProductId = Annotated[int, Field(strict=True, ge=1, le=2**31 - 1)]
Tolerance = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0, le=10_000)]


class MsaStudyCreate(Strict):
    """A study over stored products (``docs/api.md``, MSA studies).

    Type 1: the master part by ``serial`` (every cycle of it) or ``product_ids`` (a list),
    with ``reference_mm`` per point; R&R: the parts by ``serials`` (each part's every
    cycle) or ``product_ids`` (one list per part). ``tolerance_mm`` (the whole width):
    each point's 2 x tolerance per axis unless given; ``points``: every point unless given.
    """

    study: Literal["type1", "grr"]
    serial: Name | None = None
    serials: list[Name] | None = Field(default=None, max_length=500)
    product_ids: list[ProductId] | list[list[ProductId]] | None = Field(
        default=None, max_length=2000
    )
    reference_mm: dict[Name, Vec3] | None = Field(default=None, max_length=1000)
    tolerance_mm: Tolerance | None = None
    points: list[Name] | None = Field(default=None, max_length=1000)
    note: Text = ""


class MsaStudySummary(BaseModel):
    id: int
    station_id: int
    study: str
    verdict: str
    counts: dict[str, int]
    product_ids: list[Any]
    reference_mm: dict[str, list[Coordinate]] | None
    tolerance_mm: float | None
    note: str
    created_by: str
    created_at: UtcTime


class MsaVector(BaseModel):
    """One point and axis: the engine's answer (``hvi solve msa``) and its verdict; a datum
    or a vector that could not be analysed has ``verdict: null`` and a ``reason``."""

    model_config = {"extra": "allow"}

    point: str
    axis: str
    tolerance_mm: float
    datum: bool
    verdict: str | None
    reason: str


class MsaStudyPublic(MsaStudySummary):
    vectors: list[MsaVector]


class MsaStudiesPublic(BaseModel):
    data: list[MsaStudySummary]
    count: int
