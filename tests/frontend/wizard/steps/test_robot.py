"""The wizard's robot calibration step (issue 9), its callbacks called directly against
the station's live API over the simulated cell (no browser), as in
``tests/frontend/wizard/test_app.py``.

The step plans the scans (accuracy shown before scanning, the poses drawn in 3D), runs
them on the cell with progress, solves with the certified sphere distance and shows the
residuals and the parameter combinations kept and dropped; the technician then activates
it, or takes it on to the target step, whose stationary solve (previewed and stored) uses
the calibrated robot's flange poses.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import viser

from frontend.wizard.app import ROBOT_STEP, Wizard
from tests.frontend.wizard.conftest import (
    Notes,
    Station,
    calibration_history,
    connected_wizard,
    running_station,
)

N_SCANS = 24


@pytest.fixture
def station(tmp_path: Path) -> Iterator[Station]:
    with running_station(tmp_path) as running:
        yield running


def _certified_distance(station: Station) -> float:
    spheres = station.cell.driver.cell.truth.sphere_centres_base_mm  # type: ignore[attr-defined]
    return float(np.linalg.norm(spheres["sphere1"] - spheres["sphere2"]))


def _scanned(server: viser.ViserServer, station: Station) -> tuple[Wizard, Notes]:
    """Connected, in the robot step, planned and scanned."""
    wizard, notes = connected_wizard(server, station)
    wizard.go(ROBOT_STEP)
    assert wizard.state.step == ROBOT_STEP
    assert wizard.shell.title.content == "### Robot calibration (beyond the paper)"
    assert wizard.robot.gui.run_btn.disabled and wizard.robot.gui.solve_btn.disabled
    wizard.robot.gui.n_in.value = N_SCANS  # type: ignore[misc]
    wizard._action("Planning", wizard.robot.plan_robot)
    plan = wizard.state.robot.plan
    assert plan is not None, notes
    # The expected accuracy and the condition number, before any scan; poses in 3D.
    text = wizard.robot.gui.plan_md.content
    assert f"**Plan: {N_SCANS} scans**" in text
    assert f"Condition number **{plan['plan']['condition_number']:.1f}**" in text
    assert f"**{plan['plan']['expected_flange_error_mm']:.3f} mm**" in text
    nodes = wizard.cell.scene._handle_from_node_name
    assert f"/base/plan/pose_{N_SCANS:02d}" in nodes and "/base/plan/rays" in nodes
    assert not wizard.robot.gui.run_btn.disabled and wizard.robot.gui.solve_btn.disabled
    moves = station.cell.moves
    wizard._action("Scanning", wizard.robot.run_robot_scans)
    r = wizard.state.robot
    assert r.finished and len(r.scans) == N_SCANS, notes
    assert station.cell.moves == moves + N_SCANS
    assert f"**Robot scans {N_SCANS} / {N_SCANS}**" in wizard.robot.gui.scans_md.content
    assert wizard.shell.progress.value == 100.0
    assert f"/base/stripes/scan_{N_SCANS:02d}" in nodes
    assert not wizard.robot.gui.solve_btn.disabled
    return wizard, notes


def test_robot_step_plans_scans_solves_and_activates(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, notes = _scanned(server, station)
    before = calibration_history(station, "flex")
    # No certified distance entered: the solve is refused, naming the field.
    wizard._action("Solving", wizard.robot.solve_robot)
    assert notes[-1][0] == "The station refused"
    assert "certified_distance_mm" in notes[-1][1] and wizard.state.robot.calibration is None
    wizard.robot.gui.distance_in.value = _certified_distance(station)  # type: ignore[misc]
    wizard._action("Solving", wizard.robot.solve_robot)
    calibration = wizard.state.robot.calibration
    assert calibration is not None and calibration["kind"] == "robot", notes
    result = calibration["result"]
    text = wizard.robot.gui.result_md.content
    good = [scan for scan in wizard.state.robot.scans if not scan["bad"]]
    assert len(good) >= N_SCANS - 3 and len(calibration["residuals"]) == len(good)
    assert f"Residual RMS **{result['residual_rms_mm']:.4f} mm** over {len(good)} scans" in text
    assert f"Kept ({len(result['kept'])}): " in text and result["kept"][0] in text
    assert f"Dropped ({len(result['dropped'])}" in text and result["dropped"][0] in text
    assert "Hand-eye change from calibration" in text and "Flange moved" in text
    # The model the data chose, each candidate's verdict and the held-out error (issue 20).
    assert "Model: **" + " + ".join(result["terms"]) + "**" in text
    for entry in result["model_selection"]:
        assert f"- {entry['family']}: " in text
    assert f"Held-out scan RMS **{result['held_out_rms_mm']:.4f} mm**" in text
    assert f"limit {result['mismatch_threshold_mm']:.4f} mm" in text
    assert ("**Model mismatch**" in text) == result["model_mismatch"]
    assert result["residual_rms_mm"] < 0.1
    # Not yet in force.
    assert calibration_history(station, "flex")["active_id"] == before["active_id"]

    wizard.robot.gui.reason_in.value = ""  # type: ignore[misc]
    wizard.robot.ask_robot_activation()
    assert notes[-1][0] == "A reason is needed"
    wizard._action("Activating", lambda: wizard.robot.activate_robot("robot calibrated"))
    assert wizard.state.step == 5, notes
    history = calibration_history(station, "flex")
    assert history["active_id"] == calibration["id"]
    assert history["events"][-1]["why"] == "robot calibrated"
    assert wizard.state.active["flex"]["kind"] == "robot"
    assert "/base/plan/pose_01" not in wizard.cell.scene._handle_from_node_name


def test_robot_calibration_goes_on_to_the_stationary_sensors(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, notes = _scanned(server, station)
    wizard.robot.gui.distance_in.value = _certified_distance(station)  # type: ignore[misc]
    wizard._action("Solving", wizard.robot.solve_robot)
    robot = wizard.state.robot.calibration
    assert robot is not None, notes
    wizard.robot.robot_to_targets()
    assert wizard.state.step == 3 and wizard.state.hand_eye == robot
    wizard.target.gui.mounted_in.value = True  # type: ignore[misc]
    wizard.target.mount_target(True)
    wizard._action("Capturing", lambda: wizard.target.capture_target("S02"))
    capture = wizard.state.captures["S02"]
    assert capture.joints_deg is not None
    wizard._action("Solving", wizard.target.solve_targets)
    answer = wizard.state.previews["S02"]
    # The cell's preview takes the calibrated robot's flange pose, not the reported one.
    assert answer["flange_correction"] == "recorded joints"
    corrected = np.asarray(answer["T_base_flange"])
    moved = np.linalg.norm(corrected[:3, 3] - np.asarray(capture.T_base_flange)[:3, 3])
    assert moved > 0.3
    preview = np.asarray(answer["T_base_sensor"])
    wizard.go(4)
    wizard._action("Activating", lambda: wizard.review.activate("robot and S02"))
    assert wizard.state.step == 5, notes
    assert wizard.state.activated["flex"] == robot["id"]
    stored = next(
        c
        for c in calibration_history(station, "S02")["calibrations"]
        if c["id"] == wizard.state.activated["S02"]
    )
    # The station's solve used the same corrected pose (from the capture's joints).
    assert stored["inputs"]["flange_correction"] == "recorded joints"
    assert np.asarray(stored["T"])[:3, 3] == pytest.approx(preview[:3, 3], abs=1e-3)
