"""The wizard's step machine: which step may follow which, and how far each has got.

Steps 0-5 run in order (Back always, Next when the current step is complete); the robot
calibration (:data:`ROBOT_STEP`) is entered from steps 1 and 2 and left back to the step
it was entered from, or on to the target step. Pure functions of the wizard's state.
"""

from __future__ import annotations

from frontend.wizard.state import WizardState

#: The last step of the linear path (Done).
DONE_STEP = 5
#: The step off the linear path: robot calibration, entered from steps 1 and 2.
ROBOT_STEP = 6


def can_advance(s: WizardState, connected: bool) -> bool:
    """Whether the current step is complete."""
    if s.step == 0:
        return connected
    if s.step == 1:
        return s.hand_eye is not None
    if s.step == 2:
        return True
    if s.step == 3:
        return bool(s.previews) and set(s.previews) == set(s.captures)
    return False


def progress(s: WizardState, connected: bool) -> float:
    """The current step's progress, percent."""
    if s.step == 1:
        done = sum(scan.capture is not None and not scan.capture["bad"] for scan in s.scans)
        return 100.0 * done / len(s.scans) if s.scans else 0.0
    if s.step == 3:
        return 100.0 * len(s.captures) / len(s.targets) if s.targets else 0.0
    if s.step == 4:
        return 100.0 * len(s.activated) / max(1, len(s.previews) + 1)
    if s.step == ROBOT_STEP:
        if s.robot.calibration is not None:
            return 100.0
        total = len(s.robot.plan["plan"]["spheres"]) if s.robot.plan else 0
        return 100.0 * len(s.robot.scans) / total if total else 0.0
    return 100.0 if s.step in (2, DONE_STEP) or connected else 0.0


def destination(s: WizardState, step: int, connected: bool) -> int | None:
    """Where asking for ``step`` leads from the current step, ``None`` if nowhere: forward
    only when the current one is complete; the robot step from steps 1 and 2, connected."""
    if step == ROBOT_STEP:
        return step if s.step in (1, 2) and connected else None
    if step < 0 or step > DONE_STEP or (step > s.step and not can_advance(s, connected)):
        return None
    return step


def back_of(s: WizardState) -> int:
    """The step Back leads to (from the robot step: the one it was entered from)."""
    return s.robot.back_to if s.step == ROBOT_STEP else s.step - 1
