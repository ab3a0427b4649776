"""The wizard's GUI callbacks, called directly on a viser server's GUI and scene, against
the station's live API over the simulated cell (no browser).

Each test gets a fresh store (design poses in force) and a fresh simulated cell, and checks
both what the wizard shows (step, buttons, tables, notifications) and what the store holds.
"""

from __future__ import annotations

import base64
import io
import zipfile
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
import viser

from backend.engine.contract import solve
from backend.sim.driver import SimDriver
from backend.sim.stripes import aimed_flange_pose
from backend.station.captures import capture_sphere_scans, capture_stationary
from backend.station.file_driver import FileRecorder
from frontend.wizard import texts
from frontend.wizard.app import Wizard
from frontend.wizard.thumbnails import holes_overlay
from tests.frontend.wizard.conftest import (
    PARAMS,
    SEED,
    STATION,
    Station,
    calibration_history,
    connected_wizard,
    new_wizard,
    running_station,
)
from tests.utils.servers import free_port


@pytest.fixture
def station(tmp_path: Path) -> Iterator[Station]:
    with running_station(tmp_path) as running:
        yield running


def test_read_only_view_then_a_technician_connects(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, notes = new_wizard(server, station.url)
    # Without a key: the cell is drawn, nothing can be done.
    for node in ("/base", "/base/flange", "/base/flange/sensor", "/base/S01", "/base/work"):
        assert node in wizard.cell.nodes
    assert "Read-only" in wizard.shell.status.content
    assert wizard.shell.next_btn.disabled and wizard.start.gui.upload_btn.disabled
    wizard._action("Connecting", wizard.start.connect)
    assert notes[-1][0] == "The station refused"
    assert "an API key is required" in notes[-1][1] and "401" in notes[-1][1]
    wizard.start.gui.key_in.value = station.keys["quality"]  # type: ignore[misc]
    wizard._action("Connecting", wizard.start.connect)
    assert "role 'quality' may not do this" in notes[-1][1]
    assert wizard.state.step == 0 and wizard.api is None

    wizard.start.gui.key_in.value = station.keys["technician"]  # type: ignore[misc]
    wizard._action("Connecting", wizard.start.connect)
    assert notes[-1][:2] == ("Connected", "station paper_cell (simulated cell)")
    assert wizard.state.step == 1 and "Connected to **paper_cell**" in wizard.shell.status.content
    assert sorted(wizard.state.active) == sorted(s.name for s in STATION.sensors)
    assert wizard.shell.title.content == "### Step 1 of 5: Sphere scans"
    # Step 1 is not complete: no moving on, but Back is there.
    wizard.go(2)
    assert wizard.state.step == 1 and not wizard.shell.back_btn.disabled
    wizard.toggle("/base/S01", False)
    assert wizard.cell.nodes["/base/S01"].visible is False


def test_scan_plan_a_bad_scan_retaken_and_the_hand_eye(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, notes = connected_wizard(server, station)
    wizard.sphere_scans.gui.extra_in.value = 2  # type: ignore[misc]
    wizard._action("Planning", wizard.sphere_scans.propose_plan)
    scans = wizard.state.scans
    assert [s.motion for s in scans] == ["translation"] * 4 + ["rotation"] * 6 + ["translation"] * 2
    assert "Scans 0 / 12, 0 stripes taken" in wizard.sphere_scans.gui.scans_md.content
    assert (
        wizard.sphere_scans.gui.solve_btn.disabled and not wizard.sphere_scans.gui.scan_btn.disabled
    )

    # Scan 1 taken from where no sphere is in view: bad, to be retaken.
    planned = scans[0].T_base_flange
    scans[0].T_base_flange = STATION.sensor("S01").calibration_pose().tolist()
    wizard._action("Scanning", wizard.sphere_scans.scan_next)
    assert scans[0].capture is not None and scans[0].capture["bad"]
    assert notes[-1][0] == "Scan 1 is bad"
    wizard._action("Scanning", wizard.sphere_scans.scan_all)
    assert "Scans 12 / 12, 12 stripes taken" in wizard.sphere_scans.gui.scans_md.content
    assert (
        wizard.sphere_scans.gui.solve_btn.disabled
        and wizard.shell.progress.value == pytest.approx(91.7)
    )
    scans[0].T_base_flange = planned
    wizard.sphere_scans.gui.retake_in.value = "scan 1"  # type: ignore[misc]
    wizard._action("Retaking", wizard.sphere_scans.retake_selected)
    assert not scans[0].capture["bad"] and scans[0].takes == 2
    assert wizard.shell.progress.value == 100.0 and not wizard.sphere_scans.gui.solve_btn.disabled
    assert "/base/stripes/scan_12" in wizard.cell.scene._handle_from_node_name

    flex_before = calibration_history(station, "flex")
    wizard._action("Solving", wizard.sphere_scans.solve_hand_eye)
    assert wizard.state.step == 2, notes
    he = wizard.state.hand_eye
    assert he is not None and not he["active"]
    diff = wizard.state.hand_eye_diff
    assert diff is not None and diff["a"] == flex_before["active_id"] and diff["b"] == he["id"]
    text = wizard.hand_eye.gui.hand_eye_md.content
    assert f"{diff['translation_norm_mm']:.3f} mm, {diff['rotation_deg']:.4f} deg" in text
    assert f"Residual RMS **{he['result']['residual_rms_mm']:.4f} mm**" in text
    assert text.count("| translation |") == 6 and text.count("| rotation |") == 6
    # No robot model in force: the hand-eye says it went through the nominal robot.
    assert f"Hand-eye solved through **{texts.NOMINAL_ROBOT}**" in text
    assert "Warning:" not in text
    # Solved, stored, not in force.
    assert calibration_history(station, "flex")["active_id"] == flex_before["active_id"]
    wizard.go(1)
    assert wizard.state.step == 1 and wizard.state.hand_eye is not None


def test_a_scan_near_the_equator_is_used_in_plane_with_a_retake_advised_first(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, notes = connected_wizard(server, station)
    wizard._action("Planning", wizard.sphere_scans.propose_plan)
    scans = wizard.state.scans
    sim = station.cell.driver
    assert isinstance(sim, SimDriver)
    # Scan 6 aimed so that the laser plane passes 0.05 R from the sphere's centre.
    planned = np.asarray(scans[5].T_base_flange)
    scans[5].T_base_flange = aimed_flange_pose(sim.cell, planned, "equator").tolist()
    wizard._action("Scanning", wizard.sphere_scans.scan_all)
    capture = scans[5].capture
    assert capture is not None and not capture["bad"] and capture["use"] == "in-plane centre"
    assert capture["fit"]["offset_determined"] is False
    title, message = next((t, m) for t, m, *_ in notes if t.startswith("Scan 6"))
    assert title == "Scan 6 is near the sphere's equator"
    assert message.startswith("retake it towards the sphere's cap if you can")
    assert all(s.capture is not None and s.capture["use"] == "centre" for s in scans[:5])
    table = wizard.sphere_scans.gui.scans_md.content
    assert "| 6 | rotation |" in table and "retake it towards the cap if you can" in table
    assert table.count("| ok |") == 9
    # Not bad: the hand-eye can be solved. On this cell the robot's pose error dominates,
    # the default keeps the paper's solution (Eq. 9-14), which takes whole centres only:
    # the scan is listed as left out, why, and the retake advised first.
    assert not wizard.sphere_scans.gui.solve_btn.disabled
    wizard._action("Solving", wizard.sphere_scans.solve_hand_eye)
    assert wizard.state.step == 2, notes
    he = wizard.state.hand_eye
    assert he is not None
    result = he["result"]
    assert result["solution"] == "paper" and "dominates the noise" in result["solution_note"]
    used = {u["scan"]: u for u in result["scans_used"]}
    assert used[5] == {
        "scan": 5,
        "used": False,
        "fixes": None,
        "weight": 0.0,
        "reason": "left out: the paper's solution takes whole sphere centres only",
    }
    assert all(used[i]["fixes"] == "centre" for i in range(10) if i != 5)
    assert any(w.startswith("scan 5 used within its laser plane only") for w in result["warnings"])
    assert result["residuals_mm"][5] is not None
    text = wizard.hand_eye.gui.hand_eye_md.content
    assert (
        "| 6 | rotation | retake it: left out: the paper's solution takes whole sphere "
        "centres only |" in text
    )
    # The scan cost itself only: the hand-eye is the one of the other nine.
    others = {
        "sphere_radius_mm": 25.0,
        "scans": [
            {
                "T_base_flange": scan.capture["T_base_flange"],
                "motion": scan.motion,
                "profile_mm": scan.capture["profile_mm"],
            }
            for i, scan in enumerate(scans)
            if i != 5 and scan.capture is not None
        ],
    }
    alone = solve("flexible", others)
    assert np.allclose(he["T"], alone["T_flange_sensor"], atol=1e-9)


def _through_hand_eye(wizard: Wizard) -> None:
    wizard._action("Planning", wizard.sphere_scans.propose_plan)
    wizard._action("Scanning", wizard.sphere_scans.scan_all)
    wizard._action("Solving", wizard.sphere_scans.solve_hand_eye)
    assert wizard.state.step == 2
    wizard.go(3)
    assert wizard.state.targets == [s.name for s in STATION.stationary_sensors]


def test_target_needs_mounting_and_a_closed_browser_leaves_nothing_half_written(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, notes = connected_wizard(server, station)
    _through_hand_eye(wizard)
    assert wizard.target.gui.capture_btn.disabled
    wizard._action("Capturing", wizard.target.capture_next)
    assert "mount the target" in notes[-1][1] and not wizard.state.captures
    target = wizard.cell.nodes["/base/flange/sensor/target"]
    assert target.visible is False
    wizard.target.gui.mounted_in.value = True  # type: ignore[misc]
    wizard.target.mount_target(True)
    assert target.visible is True
    wizard._action("Capturing", wizard.target.capture_next)
    wizard._action("Capturing", wizard.target.capture_next)
    assert sorted(wizard.state.captures) == ["S01", "S02"]
    assert "Sensors captured 2 / 10, solved 0" in wizard.target.gui.targets_md.content
    assert wizard.shell.progress.value == 20.0 and wizard.shell.next_btn.disabled

    wizard.close()  # the browser goes away here
    flex = calibration_history(station, "flex")
    assert len(flex["calibrations"]) == 2 and len(flex["events"]) == 1
    for sensor in ("S01", "S02", "S03"):
        history = calibration_history(station, sensor)
        assert len(history["calibrations"]) == 1 and len(history["events"]) == 1


def _png(image: np.ndarray) -> str:
    return base64.b64encode(cv2.imencode(".png", image)[1].tobytes()).decode("ascii")


def test_activation_asks_a_reason_and_rolls_back_when_a_call_fails(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, notes = connected_wizard(server, station)
    _through_hand_eye(wizard)
    wizard.target.gui.mounted_in.value = True  # type: ignore[misc]
    wizard._action("Capturing", lambda: wizard.target.capture_target("S04"))
    capture = wizard.state.captures["S04"]
    overlay = holes_overlay(capture.stationary)
    green = overlay[..., 1].astype(int) - overlay[..., 0] > 100
    # A grey image with the 35 holes found circled in green.
    assert overlay.shape[1] == 360 and green.sum() > 35 * 10
    wizard._action("Solving", wizard.target.solve_targets)
    assert wizard.can_advance()
    wizard.go(4)
    assert wizard.state.step == 4
    review = wizard.review.gui.review_md.content
    table, layer = review.split("\n\n", 1)
    assert len(table.splitlines()) == 4 and "| flex |" in table and "| S04 |" in table
    assert f"Robot model in force: **{texts.NOMINAL_ROBOT}**" in layer
    assert f"Hand-eye solved through **{texts.NOMINAL_ROBOT}**" in layer
    assert "/base/new/S04" in wizard.cell.scene._handle_from_node_name

    wizard.review.gui.reason_in.value = "  "  # type: ignore[misc]
    wizard.review.ask_activation()
    assert notes[-1][0] == "A reason is needed"

    design = {s: calibration_history(station, s)["active_id"] for s in ("flex", "S04")}
    # The cell's draft of S04 spoilt: the session's solve of its image fails mid-way.
    drafts = station.cell._target_drafts._drafts
    good = drafts[capture.draft]
    drafts[capture.draft] = replace(
        good,
        stationary={**good.stationary, "image_base64": _png(np.full((480, 640), 40, np.uint8))},
    )
    wizard._action("Activating", lambda: wizard.review.activate("S04 replaced"))
    assert notes[-1][0] == "The station refused" and "422" in notes[-1][1]
    assert "stationary.image" in notes[-1][1]
    flex = calibration_history(station, "flex")
    assert flex["active_id"] == design["flex"]
    assert [e["action"] for e in flex["events"]] == ["activate", "activate", "rollback"]
    assert calibration_history(station, "S04")["active_id"] == design["S04"]
    assert wizard.state.step == 4 and not wizard.state.activated

    drafts[capture.draft] = good
    wizard._action("Activating", lambda: wizard.review.activate("S04 replaced"))
    assert wizard.state.step == 5, notes
    assert sorted(wizard.state.activated) == ["S04", "flex"]
    for sensor, calibration_id in wizard.state.activated.items():
        history = calibration_history(station, sensor)
        assert history["active_id"] == calibration_id
        assert history["events"][-1]["why"] == "S04 replaced"
    assert "Recalibration took" in wizard.review.done.done_md.content
    assert wizard.state.active["S04"]["id"] == wizard.state.activated["S04"]


def _zip(folder: Path) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w") as archive:
        for path in sorted(folder.rglob("*")):
            archive.write(path, path.relative_to(folder))
    return buffer.getvalue()


def test_offline_mode_calibrates_from_a_recording(
    server: viser.ViserServer, station: Station, tmp_path: Path
) -> None:
    recorder = FileRecorder(SimDriver(STATION, seed=SEED + 1, params=PARAMS), tmp_path / "usb")
    recorded = capture_sphere_scans(recorder)
    capture_stationary(recorder, "S01")
    wizard, notes = connected_wizard(server, station)
    wizard._action("Loading", lambda: wizard.start.use_recording("usb.zip", _zip(tmp_path / "usb")))
    assert notes[-1] == ("Offline mode", "replaying usb.zip: 11 recorded steps", "blue")
    assert "offline cell" in wizard.shell.robot_md.content
    _through_hand_eye(wizard)
    # The replayed stripes are the recorded ones, so the hand-eye is the contract's answer
    # to the scans as taken (up to the recording's 1e-6 rounding of poses and points).
    body = {
        "sphere_radius_mm": STATION.spheres[0].radius_mm,
        "scans": [
            {
                "T_base_flange": scan.T_base_flange.tolist(),
                "motion": scan.motion,
                "profile_mm": [None if np.isnan(p).any() else p.tolist() for p in scan.profile_mm],
            }
            for scan in recorded
        ],
    }
    expected = httpx.post(
        f"{station.url}/api/v1/solve/flexible",
        json=body,
        headers={"X-API-Key": station.keys["technician"]},
        timeout=60,
    ).json()
    assert wizard.state.hand_eye is not None
    np.testing.assert_allclose(wizard.state.hand_eye["T"], expected["T_flange_sensor"], atol=1e-5)
    wizard.target.gui.mounted_in.value = True  # type: ignore[misc]
    wizard._action("Capturing", wizard.target.capture_next)
    assert list(wizard.state.captures) == ["S01"]
    assert wizard.state.captures["S01"].stationary["reprojection_rms_px"] < 0.1
    # S02 was not recorded: the replay says so, the wizard notifies it.
    wizard._action("Capturing", wizard.target.capture_next)
    assert "no recorded step" in notes[-1][1] and "T_base_flange" in notes[-1][1]
    wizard._action("Switching", wizard.start.use_simulated)
    assert station.cell.mode == "simulated" and wizard.state.step == 1


def test_one_action_at_a_time_and_an_unreachable_station(
    server: viser.ViserServer, station: Station
) -> None:
    wizard, notes = connected_wizard(server, station)
    called = []
    with wizard._busy:
        wizard._action("Scanning", lambda: called.append(1))
        # While an action runs, every button of this browser waits for it.
        wizard._render()
        assert all(button.disabled for button in wizard._buttons())
    assert not called and notes[-1][0] == "Busy"
    wizard._action("Scanning", lambda: called.append(1))
    assert called == [1]

    lost, lost_notes = new_wizard(server, f"http://127.0.0.1:{free_port()}")
    assert "does not answer" in lost_notes[-1][1]
    lost.start.gui.key_in.value = "anything"  # type: ignore[misc]
    lost._action("Connecting", lost.start.connect)
    assert "does not answer" in lost_notes[-1][1] and lost.api is None
