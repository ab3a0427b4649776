"""The overview's "has a sensor moved?" section in headless Chromium, on seeded truth.

The store: the synthetic six-point station (tests/services/station_builder.py) with its
true calibrations; 260 products with seeded deviations (0.05 mm per axis) whose P03, the
one point of stationary sensor S4, reads 0.5 mm further along work y from product
SN0230 on (S4 knocked); the other sensors' points do not move. The page must show the
"moved" alarm naming S4 and the product the API names, a chart per tested sensor, and
no alarm for the others; the SPC alarms list the run rules P03's step breaks.
"""

from __future__ import annotations

from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
import pytest
from playwright.sync_api import Page
from sqlalchemy import select

from backend.services import calibrations, inspection
from backend.services.keys import create_key
from backend.services.stations import get_sensor, get_station, import_station, spec_from_yaml
from db.models import ActivationEvent
from db.session import transaction
from tests.frontend.conftest import TIMEOUT_MS, LiveServer
from tests.frontend.test_dashboard import shoot, wait_view
from tests.services.station_builder import FLEXIBLE, STATIONARY, readings, station_yaml
from tests.services.station_builder import truth as station_truth
from tests.utils.seed import put_in_force

pytestmark = pytest.mark.browser

STATION = "test_cell"
START = datetime(2026, 5, 1, tzinfo=UTC)
PRODUCTS = 260
KNOCK = 230


@pytest.fixture(scope="module")
def quality_key(live_server: LiveServer) -> str:
    t = station_truth()
    poses = {FLEXIBLE: t.T_flange_sensor, **t.T_base_sensor}
    rng = np.random.default_rng(15)
    with transaction(live_server.app.state.sessionmaker) as session:
        key = create_key(session, "quality", name="quality tester")[1]
        import_station(session, spec_from_yaml(station_yaml(STATION)))
        for name in (FLEXIBLE, *STATIONARY):
            put_in_force(session, STATION, name, poses[name], who="seed", reason="truth")
        for i in range(PRODUCTS):
            dev = {name: rng.normal(0.0, 0.05, 3) for name in ("P01", "P02", "P03")}
            if i >= KNOCK:
                dev["P03"][1] += 0.5
            rows = readings(t, {k: (float(v[0]), float(v[1]), float(v[2])) for k, v in dev.items()})
            inspection.ingest_product(
                session,
                STATION,
                f"SN{i:04d}",
                1,
                START + i * timedelta(minutes=15),
                [
                    inspection.Reading(
                        r["point"], tuple(r["p_sensor_mm"]), r.get("T_base_flange"), r.get("sensor")
                    )
                    for r in rows
                ],
                {},
            )
        # a technician tried a recalibration of S4 soon after the knock and rolled it back
        # (the events' times set to then: products here are back-dated)
        put_in_force(session, STATION, "S4", poses["S4"], who="tech", reason="S4 after the knock")
        calibrations.rollback(
            session, get_sensor(session, get_station(session, STATION).id, "S4"), "tech", "no"
        )
        events = session.scalars(select(ActivationEvent).order_by(ActivationEvent.id)).all()
        for k, event in enumerate(events[-2:]):
            event.at = START + (KNOCK + 5 + k) * timedelta(minutes=15)
    return key


def test_the_overview_names_the_moved_sensor(
    page: Page, live_server: LiveServer, quality_key: str
) -> None:
    with live_server.client(quality_key) as api:
        answer = api.get(f"/api/v1/dashboards/{STATION}/change-points").json()
    assert answer["changed"] == ["S4"]
    s4 = next(s for s in answer["sensors"] if s["sensor"] == "S4")
    # Montgomery's estimate: the last zero of the sum, which chance may put a few early
    assert abs(int(s4["changed_from"]["serial"][2:]) - KNOCK) <= 5

    page.goto(f"{live_server.url}/dashboard")
    page.fill("#key", quality_key)
    page.click("#sign-in-button")
    wait_view(page, "overview")
    page.wait_for_selector('#change-points[data-loaded="true"]', timeout=TIMEOUT_MS)
    moved = page.eval_on_selector_all(
        "#moved li.moved",
        "items => items.map(i => [i.dataset.sensor, i.dataset.serial, i.textContent])",
    )
    assert [m[:2] for m in moved] == [["S4", s4["changed_from"]["serial"]]]
    assert f"Sensor S4 moved from product {s4['changed_from']['serial']}" in moved[0][2]
    assert f"seen at {s4['alarm_at']['serial']}" in moved[0][2]
    statuses = page.eval_on_selector_all(
        "#change-points .cusum", "cards => cards.map(c => [c.dataset.sensor, c.dataset.status])"
    )
    assert statuses == [[s["sensor"], s["status"]] for s in answer["sensors"]]
    assert dict(statuses) == {FLEXIBLE: "in control", "S1": "in control", "S2": "in control",
                              "S3": "in control", "S4": "changed"}  # fmt: skip
    page.wait_for_selector(f'#change-points[data-drawn="{len(statuses)}"]', timeout=TIMEOUT_MS)
    drawn = page.eval_on_selector_all(".cusum-chart", "charts => charts.map(c => !!c.data)")
    assert drawn == [True] * len(statuses)
    shoot(page, "09_change_points")

    # the SPC alarms beside it: the API's list, and S4's point P03 along y among them
    with live_server.client(quality_key) as api:
        spc = api.get(f"/api/v1/dashboards/{STATION}/alarms").json()
    assert spc["products"] == 200  # the station's default window
    page.wait_for_selector('#spc-alarms[data-loaded="true"]', timeout=TIMEOUT_MS)
    rows = page.eval_on_selector_all(
        "#spc-alarm-table tbody tr",
        "rows => rows.map(r => [...r.children].slice(0, 3).map(c => c.textContent))",
    )
    vectors: dict[str, list[dict[str, Any]]] = {}
    for a in spc["alarms"]:  # newest first: a vector's first run is its latest
        vectors.setdefault(f"{a['point']}.{a['axis']}", []).append(a)
    assert rows == [
        [v, ", ".join(dict.fromkeys(a["rule"] for a in runs)), str(len(runs))]
        for v, runs in vectors.items()
    ]
    knocked = [a for a in spc["alarms"] if (a["point"], a["axis"]) == ("P03", "y")]
    # the chart's centre is the window's mean, which the step pulls up: runs before it
    # break the one-side rules too; after it, the step itself does
    after = {a["rule"] for a in knocked if int(a["last_serial"][2:]) >= KNOCK}
    assert after & {"WE1", "WE2", "WE3", "WE4"}
    shoot(page, "10_spc_alarms")

    # the trend of P03 y draws the two events beside the step
    page.click('#tabs a[data-tab="trend"]')
    wait_view(page, "trend")
    page.select_option("#v-point", "P03")
    page.select_option("#v-axis", "y")
    page.wait_for_selector('#trend-chart[data-drawn="P03.y"][data-events="2"]', timeout=TIMEOUT_MS)
    labels = page.evaluate(
        "() => document.getElementById('trend-chart').layout.annotations.map(a => a.text)"
    )
    with live_server.client(quality_key) as api:
        timeline = api.get(f"/api/v1/dashboards/{STATION}/events").json()["events"]
    assert labels == [e["label"] for e in timeline[:2]]  # back-dated: the oldest two
    assert labels[1].startswith("S4: calibration #") and labels[1].endswith("(rollback)")
    shoot(page, "11_trend_events")
