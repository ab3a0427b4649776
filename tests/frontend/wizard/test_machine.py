"""The wizard's step machine on made-up states: which step may follow which, and how far
each step has got."""

from __future__ import annotations

import pytest

from frontend.wizard.machine import (
    DONE_STEP,
    ROBOT_STEP,
    back_of,
    can_advance,
    destination,
    progress,
)
from frontend.wizard.state import Capture, Scan, WizardState


def _state(step: int, **kwargs: object) -> WizardState:
    state = WizardState(**kwargs)  # type: ignore[arg-type]
    state.step = step
    return state


def test_next_only_from_a_complete_step() -> None:
    assert not can_advance(_state(0), connected=False)
    assert can_advance(_state(0), connected=True)
    assert destination(_state(0), 1, connected=False) is None
    assert destination(_state(0), 1, connected=True) == 1
    assert not can_advance(_state(1), connected=True)
    assert can_advance(_state(1, hand_eye={"id": 3}), connected=True)
    assert destination(_state(1), 2, connected=True) is None
    assert destination(_state(1), 0, connected=True) == 0  # back is always open
    assert can_advance(_state(2), connected=True)
    assert destination(_state(2), 7, connected=True) is None
    assert destination(_state(4), -1, connected=True) is None


def test_the_target_step_is_complete_when_every_capture_is_previewed() -> None:
    capture = Capture("S01", 1, [], {}, {})
    state = _state(3, captures={"S01": capture, "S02": capture}, previews={"S01": {}})
    assert not can_advance(state, connected=True)
    state.previews["S02"] = {}
    assert can_advance(state, connected=True)
    assert not can_advance(_state(3), connected=True)


def test_the_robot_step_is_entered_from_steps_1_and_2_and_left_back_to_them() -> None:
    for step in (1, 2):
        assert destination(_state(step), ROBOT_STEP, connected=True) == ROBOT_STEP
        assert destination(_state(step), ROBOT_STEP, connected=False) is None
    for step in (0, 3, 4, DONE_STEP):
        assert destination(_state(step), ROBOT_STEP, connected=True) is None
    state = _state(ROBOT_STEP)
    state.robot.back_to = 2
    assert back_of(state) == 2
    assert back_of(_state(4)) == 3


def test_progress_of_each_step() -> None:
    scans = [Scan("translation", [], {"bad": False}), Scan("rotation", [], {"bad": True})]
    assert progress(_state(1, scans=scans), connected=True) == 50.0
    assert progress(_state(1), connected=True) == 0.0
    capture = Capture("S01", 1, [], {}, {})
    state = _state(3, targets=["S01", "S02", "S03", "S04"], captures={"S01": capture})
    assert progress(state, connected=True) == 25.0
    assert progress(_state(4, previews={"S01": {}}, activated={"flex": 1}), True) == 50.0
    robot = _state(ROBOT_STEP)
    robot.robot.plan = {"plan": {"spheres": ["sphere1"] * 8}}
    robot.robot.scans = [{}] * 2
    assert progress(robot, connected=True) == pytest.approx(25.0)
    robot.robot.calibration = {"id": 9}
    assert progress(robot, connected=True) == 100.0
    assert progress(_state(0), connected=False) == 0.0
    assert progress(_state(0), connected=True) == 100.0
    assert progress(_state(DONE_STEP), connected=True) == 100.0
