"""Schemas of the robot layer (``/stations/{station}/robot-models``)."""

from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel

from backend.api.schemas.common import FiniteFloat, Strict, Text


class RobotModelSummary(BaseModel):
    """A robot model without its parameters: where it came from and what it promises."""

    id: int
    source: str
    calibration_id: int | None
    parent_id: int | None
    drift_check_id: int | None
    note: str
    created_by: str
    created_at: datetime
    in_force: bool
    expected_flange_error_mm: float
    expected_point_error_mm: float
    residual_rms_mm: float


class RobotModelPublic(RobotModelSummary):
    """A robot model whole: ``model`` is ``RobotCalibration.as_json()``."""

    model: dict[str, Any]


class RobotEventPublic(BaseModel):
    """An event of the robot layer: ``activate``, ``rollback`` or ``nominal``; robot model
    ids, ``None`` standing for the nominal robot."""

    id: int
    action: str
    activated_id: int | None
    previous_id: int | None
    who: str
    why: str
    at: datetime


class RobotModelsPublic(BaseModel):
    """The station's robot layer: every model, the one in force (``None``: the nominal
    robot), every event, and a warning if the hand-eye in force was solved through
    another robot model than the one in force."""

    station: str
    in_force_id: int | None
    data: list[RobotModelSummary]
    count: int
    events: list[RobotEventPublic]
    warnings: list[str]


class DifferenceStats(BaseModel):
    median: float
    rms: float
    max: float


class FlangeError(BaseModel):
    before: float
    after: float


class NominalPreviewPublic(BaseModel):
    """The predicted loss of going back to the nominal robot, mm (see
    ``backend/services/robot_models.nominal_preview``)."""

    robot_model_id: int
    poses: int
    poses_from: str
    flange_difference_mm: DifferenceStats
    flange_error_mm: FlangeError
    point_difference_mm: DifferenceStats | None
    hand_eye_calibration_id: int | None


class BackToNominal(Strict):
    """Why, and the predicted loss confirmed: the preview's median flange difference, mm
    (to 0.001 mm)."""

    why: Text
    confirm_loss_mm: FiniteFloat
