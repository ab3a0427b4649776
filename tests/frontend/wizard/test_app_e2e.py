"""A whole recalibration in headless Chromium, against the simulated cell.

Playwright clicks the wizard through every step (start, sphere scans with one retake,
hand-eye, target captures of the ten stationary sensors, review and activation with a
reason), saving a screenshot of each into ``artifacts/screenshots/wizard/``. Then the API
is asked what was stored: every sensor has a new calibration, in force, activated by the
technician's key with the reason given, and within tolerance of the simulator's truth.
"""

from __future__ import annotations

import time

import httpx
import numpy as np
from playwright.sync_api import Browser, Locator, Page, expect

from backend.engine.frames import invert, rotation_angle_deg
from backend.sim.driver import SimDriver
from tests.frontend.wizard.conftest import DESIGN_REASON, SCREENSHOTS, STATION, Station

#: Long steps (ten target captures) on two loaded cores.
STEP_TIMEOUT_MS = 180_000
REASON = "S04 replaced after a collision"
#: Against the simulator's truth. The robot's absolute error (1-3 mm: the poses reported are
#: the nominal model's) enters both solves, as on a real cell; Eq. 23 carries it, at the
#: calibration pose, straight into T_base_sensor (the per-point offsets of Eq. 24-25 are what
#: remove it from the measurements). Seed 11 gives about 0.7 mm / 0.06 deg for the hand-eye
#: and 1.1-2.9 mm / 0.10-0.16 deg for the stationary sensors.
HAND_EYE_TOLERANCE = (1.5, 0.15)  # mm, deg
STATIONARY_TOLERANCE = (4.0, 0.3)  # mm, deg


def _shot(page: Page, name: str) -> None:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / f"{name}.png"))


def _field(page: Page, label: str) -> Locator:
    """The input of the GUI row labelled ``label`` (viser's labels name no input id)."""
    row = page.locator(".mantine-Flex-root", has=page.get_by_text(label, exact=True))
    return row.locator("input").first


def _button(page: Page, name: str) -> None:
    button = page.get_by_role("button", name=name, exact=True)
    expect(button).to_be_enabled()
    button.click()


def test_a_whole_recalibration_in_the_browser(
    page: Page, browser: Browser, station: Station, wizard_url: str
) -> None:
    started = time.monotonic()
    page.goto(wizard_url)
    expect(page.get_by_text("Read-only view: connect with a technician key.")).to_be_visible()
    expect(page.locator("canvas").first).to_be_visible()
    _shot(page, "00_read_only")

    _field(page, "Technician key").fill(station.keys["technician"])
    _button(page, "Connect")
    expect(page.get_by_text("Step 1 of 5: Sphere scans")).to_be_visible()
    _shot(page, "01_connected")

    # A second tab has its own wizard: read-only, at the start, not driven by the first.
    other = browser.new_context(viewport={"width": 1400, "height": 1000})
    tab = other.new_page()
    tab.goto(wizard_url)
    expect(tab.get_by_text("Step 0 of 5: Start")).to_be_visible()
    expect(tab.get_by_text("Read-only view: connect with a technician key.")).to_be_visible()
    other.close()

    _button(page, "Propose scan plan")
    expect(page.get_by_text("Scans 0 / 10")).to_be_visible()
    _button(page, "Scan all")
    expect(page.get_by_text("Scans 10 / 10, 10 stripes taken")).to_be_visible(
        timeout=STEP_TIMEOUT_MS
    )
    _button(page, "Retake scan")
    expect(page.get_by_text("Scans 10 / 10, 11 stripes taken")).to_be_visible()
    _shot(page, "02_sphere_scans")

    _button(page, "Solve hand-eye")
    expect(page.get_by_text("Step 2 of 5: Hand-eye")).to_be_visible(timeout=STEP_TIMEOUT_MS)
    expect(page.get_by_text("Residual RMS")).to_be_visible()
    _shot(page, "03_hand_eye")

    _button(page, "Next")
    expect(page.get_by_text("Step 3 of 5: Target")).to_be_visible()
    _field(page, "Target mounted").check()
    _button(page, "Capture all sensors")
    expect(page.get_by_text("Sensors captured 10 / 10")).to_be_visible(timeout=STEP_TIMEOUT_MS)
    _button(page, "Solve stationary sensors")
    expect(page.get_by_text("solved 10")).to_be_visible(timeout=STEP_TIMEOUT_MS)
    _shot(page, "04_target")

    _button(page, "Next")
    expect(page.get_by_text("Step 4 of 5: Review and activate")).to_be_visible()
    _field(page, "Reason").fill(REASON)
    _field(page, "Reason").press("Enter")
    _shot(page, "05_review")
    _button(page, "Activate")
    expect(page.get_by_text("Activate the new calibrations?")).to_be_visible()
    _shot(page, "06_confirm")
    _button(page, "Confirm activation")
    expect(page.get_by_text("Recalibration took")).to_be_visible(timeout=STEP_TIMEOUT_MS)
    _shot(page, "07_done")
    browser_s = time.monotonic() - started
    took = page.get_by_text("Recalibration took").inner_text()
    print(f"\nwhole browser session: {browser_s:.1f} s; the wizard says: {took}")

    sim = station.cell.driver
    assert isinstance(sim, SimDriver)
    truth = sim.cell.truth
    expected = {STATION.flexible_sensor.name: truth.T_flange_flex, **truth.T_base_sensor}
    api = httpx.Client(
        base_url=f"{station.url}/api/v1", headers={"X-API-Key": station.keys["quality"]}
    )
    for sensor, T_true in expected.items():
        history = api.get(f"/stations/{STATION.name}/sensors/{sensor}/calibrations").json()
        assert history["active_id"] is not None, sensor
        active = next(c for c in history["calibrations"] if c["id"] == history["active_id"])
        assert active["created_by"] == "technician-wizard-test"
        assert active["session_id"] is not None
        before, event = history["events"]
        assert before["why"] == DESIGN_REASON and event["previous_id"] == before["activated_id"]
        assert (event["action"], event["why"], event["who"]) == (
            "activate",
            REASON,
            "technician-wizard-test",
        )
        T = np.asarray(active["T"])
        dt = float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))
        dr = rotation_angle_deg((invert(T_true) @ T)[:3, :3])
        limit = (
            HAND_EYE_TOLERANCE if sensor == STATION.flexible_sensor.name else STATIONARY_TOLERANCE
        )
        print(f"{sensor}: {dt:.3f} mm, {dr:.4f} deg from the truth")
        assert dt < limit[0] and dr < limit[1], (sensor, dt, dr)
