"""What one browser's wizard holds: the scans, the target drafts, the results. Nothing of
it is stored until a step's end (see :mod:`frontend.wizard.app`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class Scan:
    """One planned sphere scan and, once taken, its capture."""

    motion: str
    T_base_flange: list[list[float]]
    capture: dict[str, Any] | None = None
    takes: int = 0


@dataclass
class Capture:
    """One stationary sensor's target capture, kept by the cell as draft ``draft``: the
    flange pose, both cameras' answers (images for the thumbnails, holes found) and the
    joints the controller reported (``None`` where a recording has none)."""

    sensor: str
    draft: int
    T_base_flange: list[list[float]]
    flex: dict[str, Any]
    stationary: dict[str, Any]
    joints_deg: list[float] | None = None


@dataclass
class RobotStep:
    """The robot calibration step: its session, plan, scans taken, and the result."""

    session_id: int | None = None
    plan: dict[str, Any] | None = None
    run: int | None = None
    scans: list[dict[str, Any]] = field(default_factory=list)
    finished: bool = False
    calibration: dict[str, Any] | None = None
    diff: dict[str, Any] | None = None
    back_to: int = 1


@dataclass
class WizardState:
    """Everything one browser's wizard holds (nothing of it is stored until activation)."""

    step: int = 0
    station: str = ""
    flexible: str = ""
    radius_mm: float = 0.0
    scans: list[Scan] = field(default_factory=list)
    hand_eye: dict[str, Any] | None = None
    hand_eye_diff: dict[str, Any] | None = None
    active: dict[str, dict[str, Any]] = field(default_factory=dict)
    targets: list[str] = field(default_factory=list)
    target_poses: dict[str, list[list[float]]] = field(default_factory=dict)
    captures: dict[str, Capture] = field(default_factory=dict)
    previews: dict[str, dict[str, Any]] = field(default_factory=dict)
    activated: dict[str, int] = field(default_factory=dict)
    started_at: float | None = None
    elapsed_s: float | None = None
    robot: RobotStep = field(default_factory=RobotStep)
    #: The station's robot layer as ``GET /stations/{s}/robot-models`` answers it.
    robot_layer: dict[str, Any] | None = None
