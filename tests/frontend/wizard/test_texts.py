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


LAYER = {
    "in_force_id": 7,
    "data": [
        {"id": 5, "source": "identified", "calibration_id": 40, "created_at": "2026-12-01T08:00",
         "expected_flange_error_mm": 0.0314},
        {"id": 7, "source": "drift", "calibration_id": 40, "created_at": "2026-12-09T06:00",
         "expected_flange_error_mm": 0.0271},
    ],
    "warnings": ["the flexible sensor's hand-eye (calibration 40) was solved through ..."],
}  # fmt: skip


def test_robot_models_are_named_with_their_source_date_and_flange_error() -> None:
    assert texts.robot_model_label(LAYER, 5) == (
        "robot model #5 (identified 2026-12-01, flange ±0.031 mm)"
    )
    assert texts.robot_model_label(LAYER, None) == texts.NOMINAL_ROBOT
    assert texts.robot_model_label(LAYER, 9) == "robot model #9"  # not listed (yet)


def test_a_hand_eye_solved_through_another_robot_model_is_warned_of() -> None:
    state = WizardState(robot_layer=LAYER)
    old = {"id": 41, "kind": "flexible", "result": {"robot_model_id": 5}}
    text = texts.robot_layer_text(state, old)
    assert "Robot model in force: **robot model #7 (drift 2026-12-09" in text
    assert "Hand-eye solved through **robot model #5 (identified" in text
    assert "Warning: this hand-eye was solved through robot model #5" in text
    same = texts.robot_layer_text(state, {**old, "result": {"robot_model_id": 7}})
    assert "Warning" not in same
    # A robot calibration goes in force with its own model.
    own = texts.robot_layer_text(state, {"id": 40, "kind": "robot", "result": {}})
    assert "Identified with it: **robot model #5" in own and "Warning" not in own
    # The robot step shows the station's own warning.
    assert texts.robot_layer_text(state, None).endswith(f"Warning: {LAYER['warnings'][0]}")


def test_the_back_to_nominal_dialog_states_the_predicted_loss() -> None:
    preview = {
        "robot_model_id": 7, "poses": 58, "poses_from": "robot scans",
        "flange_difference_mm": {"median": 0.4123, "rms": 0.45, "max": 0.9},
        "flange_error_mm": {"before": 0.027, "after": 0.4123},
        "point_difference_mm": {"median": 0.51, "rms": 0.55, "max": 1.2},
    }  # fmt: skip
    body = texts.nominal_confirm_text(preview, "robot repaired")
    assert "the flange moves by **0.412 mm** (median; rms 0.450, max 0.900 mm) over 58 " in body
    assert "flange error 0.027 mm before, about 0.412 mm after" in body
    assert "points move by **0.510 mm** (median, max 1.200 mm)" in body
    assert "*robot repaired*" in body
    assert "points move" not in texts.nominal_confirm_text(
        {**preview, "point_difference_mm": None}, "x"
    )


def test_the_hand_eye_table_says_which_scans_were_left_out_and_advises_a_retake() -> None:
    from frontend.wizard.state import Scan

    pose = np.eye(4).tolist()
    state = WizardState(
        scans=[Scan("translation", pose), Scan("rotation", pose), Scan("rotation", pose)],
        hand_eye={
            "id": 3,
            "kind": "flexible",
            "session_id": 9,
            "T": np.eye(4).tolist(),
            "result": {
                "residual_rms_mm": 0.01,
                "residuals_mm": [0.012, None, 0.008],
                "warnings": ["scan 1 left out: arc too short"],
                "scans_used": [
                    {"scan": 0, "used": True, "fixes": "centre", "weight": 1.0, "reason": ""},
                    {
                        "scan": 1,
                        "used": False,
                        "fixes": None,
                        "weight": 0.0,
                        "reason": "arc too short",
                    },
                    {
                        "scan": 2,
                        "used": True,
                        "fixes": "in-plane centre",
                        "weight": 1.0,
                        "reason": "near the equator",
                    },
                ],
            },
        },
    )
    rows = texts.hand_eye_text(state).splitlines()
    assert rows[-3:] == [
        "| 1 | translation | 0.0120 |",
        "| 2 | rotation | retake it: left out (arc too short) |",
        "| 3 | rotation | 0.0080 (retake it: in-plane only) |",
    ]


def _robot_answer(held: float, mismatch: bool) -> dict[str, object]:
    return {
        "id": 12,
        "session_id": 3,
        "T": np.eye(4).tolist(),
        "result": {
            "residuals_mm": [0.03, 0.05],
            "residual_rms_mm": 0.0412,
            "condition_number": 55.0,
            "expected_flange_error_mm": 0.031,
            "kept": ["A1.x"],
            "dropped": [],
            "terms": ["geometry", "compliance"],
            "model_selection": [
                {"family": "transmission.1", "taken": False,
                 "reason": "held-out RMS 0.0700 -> 0.0698 mm: not lower by more than 2%"},
            ],
            "held_out_rms_mm": held,
            "held_out_folds": 5,
            "mismatch_threshold_mm": 0.0612,
            "model_mismatch": mismatch,
        },
    }  # fmt: skip


def test_the_robot_result_shows_the_model_mismatch_verdict_with_its_figures() -> None:
    """Issue 20: the robot step states the held-out error and its limit, and in bold when
    the model does not describe the arm; a calibration solved before it shows neither."""
    bad = texts.robot_text(_robot_answer(0.0812, True), None)
    assert "Model: **geometry + compliance**" in bad
    assert "- transmission.1: not taken (held-out RMS 0.0700 -> 0.0698 mm" in bad
    assert "Held-out scan RMS **0.0812 mm** (5-fold cross-validation), limit 0.0612 mm" in bad
    assert "**Model mismatch**: the held-out error 0.0812 mm stays above the limit" in bad
    good = texts.robot_text(_robot_answer(0.0401, False), None)
    assert "Held-out scan RMS **0.0401 mm**" in good and "Model mismatch" not in good
    old = _robot_answer(0.0401, False)
    result = old["result"]
    assert isinstance(result, dict)
    result["held_out_rms_mm"] = None
    assert "Held-out" not in texts.robot_text(old, None)
