"""Offline mode in headless Chromium: a recording made on a cell is uploaded as a zip and
the hand-eye is calibrated from it, then the wizard goes back to the simulated cell."""

from __future__ import annotations

import zipfile
from pathlib import Path

import httpx
import numpy as np
from playwright.sync_api import Page, expect

from backend.sim.driver import SimDriver
from backend.station.captures import capture_sphere_scans
from backend.station.file_driver import FileRecorder
from tests.frontend.wizard.conftest import PARAMS, SEED, STATION, Station
from tests.frontend.wizard.test_app_e2e import STEP_TIMEOUT_MS, _button, _field, _shot


def test_offline_mode_from_an_uploaded_recording(
    page: Page, station: Station, wizard_url: str, tmp_path: Path
) -> None:
    folder = tmp_path / "usb"
    capture_sphere_scans(FileRecorder(SimDriver(STATION, seed=SEED + 2, params=PARAMS), folder))
    recording = tmp_path / "recording.zip"
    with zipfile.ZipFile(recording, "w") as archive:
        for path in sorted(folder.rglob("*")):
            archive.write(path, path.relative_to(folder))

    page.goto(wizard_url)
    _field(page, "Technician key").fill(station.keys["technician"])
    _button(page, "Connect")
    expect(page.get_by_text("Step 1 of 5: Sphere scans")).to_be_visible()
    page.get_by_text("Offline mode", exact=True).click()
    upload = page.get_by_role("button", name="Upload recording (zip)")
    expect(upload).to_be_enabled()
    with page.expect_file_chooser() as chooser:
        upload.click()
    chooser.value.set_files(str(recording))
    expect(page.get_by_text("replaying recording.zip: 10 recorded steps")).to_be_visible(
        timeout=STEP_TIMEOUT_MS
    )
    assert station.cell.mode == "offline"
    expect(page.get_by_text("(offline cell)", exact=False)).to_be_attached()

    _button(page, "Propose scan plan")
    _button(page, "Scan all")
    expect(page.get_by_text("Scans 10 / 10, 10 stripes taken")).to_be_visible(
        timeout=STEP_TIMEOUT_MS
    )
    _button(page, "Solve hand-eye")
    expect(page.get_by_text("Step 2 of 5: Hand-eye")).to_be_visible(timeout=STEP_TIMEOUT_MS)
    _shot(page, "08_offline_hand_eye")
    # The hand-eye solved from the replay is stored like any other, not in force yet.
    history = httpx.get(
        f"{station.url}/api/v1/stations/{STATION.name}/sensors/flex/calibrations",
        headers={"X-API-Key": station.keys["quality"]},
    ).json()
    design, offline = history["calibrations"]
    assert (
        history["active_id"] == design["id"] and offline["created_by"] == "technician-wizard-test"
    )
    assert len(offline["inputs"]["scans"]) == 10
    _button(page, "Back")
    _button(page, "Use the simulated cell")
    expect(page.get_by_text("the wizard drives the simulated cell")).to_be_visible()
    assert station.cell.mode == "simulated"
    assert np.isfinite(station.cell.state()["robot"]["joints_deg"]).all()
