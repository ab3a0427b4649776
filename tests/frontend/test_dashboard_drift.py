"""The dashboard's overview shows the drift checks' trend against their limit and warns
when the last one is out with its update not in force (headless Chromium, live API).

The store: the paper cell with a robot model in force (tests/utils/drift.py), one check of
the model itself (ok) and one of it warmed (out, not applied), through the service.
"""

from __future__ import annotations

import numpy as np
import pytest
from playwright.sync_api import Page, expect

from backend.services import drift_checks
from backend.services.keys import create_key
from backend.services.stations import get_station, import_station, spec_from_config
from db.session import transaction
from tests.frontend.conftest import SCREENSHOTS, LiveServer
from tests.utils.drift import IN_FORCE, STATION, commission_robot, scans_at, warmed

pytestmark = pytest.mark.browser


def _checked(live_server: LiveServer) -> tuple[str, list[int]]:
    with transaction(live_server.app.state.sessionmaker) as session:
        import_station(session, spec_from_config(STATION))
        commission_robot(session, STATION.name, IN_FORCE)
        station_id = get_station(session, STATION.name).id
        plan = drift_checks.plan(session, station_id)
        ids = []
        for truth in (IN_FORCE, warmed(IN_FORCE)):
            scans = scans_at(truth, np.asarray(plan["joints_deg"]), plan["spheres"])
            body = [
                {"sphere": s.sphere, "joints_deg": list(s.joints_deg), "centre_mm": list(c)}
                for s, c in ((s, s.centre_sensor_mm) for s in scans)
            ]
            ids.append(drift_checks.run_drift_check(session, station_id, body, "plc").id)
        return create_key(session, "quality")[1], ids


def test_overview_draws_the_drift_trend_and_warns_of_the_last_out(
    page: Page, live_server: LiveServer
) -> None:
    key, (ok_id, out_id) = _checked(live_server)
    page.goto(f"{live_server.url}/dashboard/")
    page.fill("#key", key)
    page.click("#sign-in-button")
    expect(page.locator("#drift-chart .main-svg").first).to_be_visible()
    expect(page.locator("#drift-table tbody tr")).to_have_count(2)
    expect(page.locator("#drift-last")).to_contain_text(f"Last check #{out_id}")
    expect(page.locator("#drift-last")).to_contain_text("OUT of its 0.05 mm limit")
    warning = page.locator('#warnings li[data-kind="drift_check"]')
    expect(warning).to_contain_text(f"drift check {out_id}:")
    expect(warning).to_contain_text("its update is not in force")
    # The chart's three traces: the residual RMS, after the update, the limit.
    traces = page.evaluate("document.getElementById('drift-chart').data.map((t) => t.name)")
    assert traces == ["residual RMS", "after the update", "limit"]
    ids = page.evaluate("document.getElementById('drift-chart').data[0].text")
    assert ids == [f"#{ok_id}", f"#{out_id}"]
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.locator("#drift-checks").screenshot(path=str(SCREENSHOTS / "overview-drift-checks.png"))
