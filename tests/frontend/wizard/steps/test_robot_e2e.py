"""The robot calibration step in headless Chromium, against the simulated cell.

Playwright enters the step from the sphere scans, plans 24 scans (the expected accuracy
shown before scanning), runs them, solves with the certified sphere distance and activates
the result with a reason; screenshots go to ``artifacts/screenshots/wizard/robot_*.png``.
Then the API says what is in force: the robot calibration, audited with the reason.
"""

from __future__ import annotations

import httpx
import numpy as np
from playwright.sync_api import Page, expect

from backend.sim.driver import SimDriver
from tests.frontend.wizard.conftest import SCREENSHOTS, STATION, Station
from tests.frontend.wizard.test_app_e2e import STEP_TIMEOUT_MS, _button, _field

REASON = "robot serviced: kinematics recalibrated"


def _shot(page: Page, name: str) -> None:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / f"robot_{name}.png"))


def test_the_robot_step_in_the_browser(page: Page, station: Station, wizard_url: str) -> None:
    sim = station.cell.driver
    assert isinstance(sim, SimDriver)
    spheres = sim.cell.truth.sphere_centres_base_mm
    distance = float(np.linalg.norm(spheres["sphere1"] - spheres["sphere2"]))

    page.goto(wizard_url)
    _field(page, "Technician key").fill(station.keys["technician"])
    _button(page, "Connect")
    expect(page.get_by_text("Step 1 of 5: Sphere scans")).to_be_visible()
    _button(page, "Robot calibration (60 scans)")
    expect(page.get_by_text("Robot calibration (beyond the paper)")).to_be_visible()
    _field(page, "Scans").fill("24")
    _field(page, "Scans").press("Enter")
    _button(page, "Plan robot scans")
    expect(page.get_by_text("Plan: 24 scans")).to_be_visible(timeout=STEP_TIMEOUT_MS)
    expect(page.get_by_text("Expected flange position error after calibration")).to_be_visible()
    _shot(page, "01_plan")
    _button(page, "Run robot scans")
    expect(page.get_by_text("Robot scans 24 / 24")).to_be_visible(timeout=STEP_TIMEOUT_MS)
    _shot(page, "02_scanned")
    _field(page, "Certified distance mm").fill(f"{distance:.3f}")
    _field(page, "Certified distance mm").press("Enter")
    _button(page, "Solve robot calibration")
    expect(page.get_by_text("Kept (")).to_be_visible(timeout=STEP_TIMEOUT_MS)
    expect(page.get_by_text("Dropped (")).to_be_visible()
    _shot(page, "03_solved")
    _field(page, "Reason for the robot calibration").fill(REASON)
    _field(page, "Reason for the robot calibration").press("Enter")
    _button(page, "Activate robot calibration")
    expect(page.get_by_text("Activate the robot calibration?")).to_be_visible()
    _button(page, "Confirm activation")
    expect(page.get_by_text("Step 5 of 5: Done")).to_be_visible(timeout=STEP_TIMEOUT_MS)
    _shot(page, "04_done")

    with httpx.Client(
        base_url=f"{station.url}/api/v1", headers={"X-API-Key": station.keys["quality"]}
    ) as api:
        history = api.get(f"/stations/{STATION.name}/sensors/flex/calibrations").json()
    active = next(c for c in history["calibrations"] if c["id"] == history["active_id"])
    # Every good scan of the 24 was solved (a stripe the cell flags bad is left out).
    assert active["kind"] == "robot"
    assert 20 <= len(active["residuals"]) == len(active["inputs"]["scans"]) <= 24
    assert abs(active["inputs"]["certified_distance_mm"] - distance) < 1e-3
    event = history["events"][-1]
    assert (event["why"], event["who"]) == (REASON, "technician-wizard-test")
