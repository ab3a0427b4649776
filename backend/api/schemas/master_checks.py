"""Schemas of the master-part checks (``/stations/{station}/master-checks``)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from pydantic import BaseModel, Field

from backend.api.routes.products import PointReadingCreate
from backend.api.schemas.common import Strict, Text, UtcTime


class MasterLoad(Strict):
    """One load of the master part: every feature point's reading, as a product's."""

    readings: list[PointReadingCreate] = Field(min_length=1, max_length=10_000)


class MasterReferenceCreate(Strict):
    """The master's reference loads (right after commissioning), why, and its serial
    (the station's ``master_check.serial`` unless given)."""

    loads: list[MasterLoad] = Field(min_length=1, max_length=20)
    why: Annotated[Text, Field(min_length=1)]
    serial: Annotated[str, Field(min_length=1, max_length=100)] | None = None


class MasterCheckCreate(Strict):
    """A check's loads of the master; ``limit_mm``: the station's unless given."""

    loads: list[MasterLoad] = Field(min_length=1, max_length=20)
    limit_mm: Annotated[float, Field(gt=0, le=10)] | None = None


class MasterApply(Strict):
    """Why the update is put in force (the audit's reason)."""

    why: Annotated[Text, Field(min_length=1)]


class MasterReferencePublic(BaseModel):
    id: int
    station_id: int
    serial: str
    loads: int
    points: dict[str, list[float]]
    calibration_ids: dict[str, int]
    robot_model_id: int | None
    why: str
    created_by: str
    created_at: UtcTime


class MasterSensorShift(BaseModel):
    """One stationary sensor's motion since the reference (base frame)."""

    sensor: str
    translation_mm: list[float]
    rotation_deg: list[float]
    shift_mm: float
    fixed: list[str]
    dropped: list[str]
    verdict: str
    plausible: bool
    reason: str


class MasterCheckSummary(BaseModel):
    """A check as the trend lists it."""

    id: int
    station_id: int
    reference_id: int
    loads: int
    calibration_ids: dict[str, int]
    verdict: str
    limit_mm: float
    shift_max_mm: float
    flexible_residual_rms_mm: float
    plausible: bool
    alarm: str
    sensors: list[MasterSensorShift]
    proposed: dict[str, list[list[float]]]
    applied: bool
    applied_calibration_ids: dict[str, int] | None
    applied_by: str | None
    applied_at: datetime | None
    created_by: str
    created_at: UtcTime


class MasterCheckPublic(MasterCheckSummary):
    """A whole check: with the engine's answer (each load's seating, the deviations per
    point, each sensor's motion, residuals and repeatability)."""

    result: dict[str, Any]


class MasterChecksPublic(BaseModel):
    data: list[MasterCheckSummary]
    count: int
