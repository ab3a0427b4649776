"""Schemas of the drift checks (``/stations/{station}/drift-checks``)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from pydantic import BaseModel, Field, model_validator

from backend.api.schemas.common import FiniteFloat, Name, Strict, Text, Vec3

Row3 = tuple[FiniteFloat, FiniteFloat, FiniteFloat]
Joints = tuple[FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat, FiniteFloat]


class DriftScan(Strict):
    """One scan of a drift check, as a robot scan: the sphere, the joints the controller
    reported, and either the stripe or the sphere centre (flexible sensor frame, mm)."""

    sphere: Name
    joints_deg: Joints
    profile_mm: list[Row3 | None] | None = Field(default=None, max_length=100_000)
    centre_mm: Vec3 | None = None

    @model_validator(mode="after")
    def _one_source(self) -> DriftScan:
        if (self.profile_mm is None) == (self.centre_mm is None):
            raise ValueError("give exactly one of profile_mm and centre_mm")
        return self


class DriftCheckCreate(Strict):
    """A drift check's scans (the plan's, in its order); ``limit_mm``: the station's unless
    given."""

    scans: list[DriftScan] = Field(min_length=1, max_length=30)
    limit_mm: Annotated[float, Field(gt=0, le=10)] | None = None


class DriftApply(Strict):
    """Why the update is put in force (the audit's reason)."""

    why: Annotated[Text, Field(min_length=1)]


class DriftPlanPublic(BaseModel):
    robot_model_id: int
    hand_eye_calibration_id: int
    seed: int
    limit_mm: float
    joints_deg: list[list[float]]
    spheres: list[str]
    centre_sensor_mm: list[list[float]]
    singular_values: list[float]
    condition_number: float
    identifiable: list[str]
    dropped: list[str]
    expected_std: dict[str, float]
    travel_deg: float
    candidates: int


class DriftCheckSummary(BaseModel):
    """A check as the trend lists it."""

    id: int
    station_id: int
    robot_model_id: int
    hand_eye_calibration_id: int
    verdict: str
    limit_mm: float
    residual_rms_mm: float
    residual_max_mm: float
    residual_rms_after_mm: float
    plausible: bool
    alarm: str
    applied: bool
    applied_robot_model_id: int | None
    applied_calibration_id: int | None
    applied_by: str | None
    applied_at: datetime | None
    estimate: dict[str, float]
    sensor_offset_mm: list[float]
    created_by: str
    created_at: datetime


class DriftCheckPublic(DriftCheckSummary):
    """A whole check: with the engine's answer (residuals before and after, estimate and
    its std, conditioning, warnings) and the scans as stored."""

    result: dict[str, Any]
    scans: list[dict[str, Any]]


class DriftChecksPublic(BaseModel):
    data: list[DriftCheckSummary]
    count: int
