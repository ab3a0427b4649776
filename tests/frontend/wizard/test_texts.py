"""The wizard's words on made-up states and answers: titles, tables and results."""

from __future__ import annotations

import numpy as np

from backend.engine.frames import transform_from_xyzabc
from frontend.wizard import texts
from frontend.wizard.machine import ROBOT_STEP
from frontend.wizard.state import Capture, WizardState


def test_titles_number_the_linear_steps_only() -> None:
    assert texts.title_text(3, ROBOT_STEP) == "### Step 3 of 5: Target"
    assert texts.title_text(ROBOT_STEP, ROBOT_STEP) == "### Robot calibration (beyond the paper)"
    assert set(texts.INSTRUCTIONS) == set(range(len(texts.STEPS)))


def test_the_targets_table_counts_captures_and_previews() -> None:
    flex = {"reprojection_rms_px": 0.1234}
    state = WizardState(
        targets=["S01", "S02", "S03"],
        captures={
            "S01": Capture("S01", 1, [], flex, {"reprojection_rms_px": None}),
            "S02": Capture("S02", 2, [], flex, {"reprojection_rms_px": 0.2}),
        },
        previews={"S02": {"reprojection_rms_px": {"flex": 0.11, "stationary": 0.22}}},
    )
    rows = texts.targets_table(state).splitlines()
    assert rows[0] == "**Sensors captured 2 / 3, solved 1**"
    assert rows[4:] == [
        "| S01 | 0.123 | - | - |",
        "| S02 | 0.123 | 0.200 | rms 0.110 / 0.220 |",
        "| S03 | | | pending |",
    ]
    assert texts.targets_table(WizardState()) == ""


def test_the_review_table_gives_the_change_from_the_calibration_in_force() -> None:
    old = transform_from_xyzabc([100.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    new = transform_from_xyzabc([103.0, 4.0, 0.0, 0.0, 0.0, 2.0])
    state = WizardState(active={"S01": {"T": old.tolist()}})
    rows = texts.review_table(state, {"S01": new, "S02": np.eye(4)}).splitlines()
    assert rows[2] == "| S01 | 100.0 0.0 0.0 | 103.0 4.0 0.0 | 5.00 | 2.000 |"
    assert rows[3] == "| S02 | none | 0.0 0.0 0.0 | | |"


def test_the_plan_text_counts_the_scans_per_sphere() -> None:
    plan = {
        "hand_eye_calibration_id": None,
        "plan": {
            "spheres": ["sphere2", "sphere1", "sphere1"],
            "condition_number": 12.34,
            "noise_amplification": 0.5,
            "expected_flange_error_mm": 0.0321,
        },
    }
    text = texts.plan_text(plan)
    assert "**Plan: 3 scans** (2 x sphere1, 1 x sphere2), starting from the design pose" in text
    assert "Condition number **12.3**" in text and "**0.032 mm**" in text
    assert "hand-eye calibration 7" in texts.plan_text({**plan, "hand_eye_calibration_id": 7})
