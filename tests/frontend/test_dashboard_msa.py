"""The dashboard's MSA view end to end in headless Chromium, on a live API.

The store: the synthetic six-point station with 5 parts measured 3 times each and a
master part measured 25 times (written through the store builder), a gauge R&R of the
parts and a Type-1 study of the master (through the service). The repeatability differs
by point so that the R&R shows each AIAG band: P01 about 6 % of its tolerance
(acceptable), P02 about 18 % (conditional), P03 about 45 % (unacceptable in x and z, 27 %
in y with this seed's 10 degrees of freedom). In the browser:
the latest study first, its verdict, every row against the API's answer in its order
(worst first) and colour, the datums last; the points filter; the other study.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from playwright.sync_api import Page, expect

from backend.services import msa
from backend.services.keys import create_key
from db.session import transaction
from tests.frontend.conftest import SCREENSHOTS, TIMEOUT_MS, LiveServer
from tests.services.station_builder import POINTS
from tests.services.store_builder import insert_products, stored_station

pytestmark = pytest.mark.browser

NAMES = [p[0] for p in POINTS]
DATUM = {"A": "yz", "B": "xyz", "C": "z"}
#: Repeatability per point (mm): against T = 2 x tolerance, 600 EV / T %GRR.
EV = {"A": 0.01, "B": 0.0, "C": 0.01, "P01": 0.02, "P02": 0.06, "P03": 0.12}
PARTS, REPEATS, MASTER = 5, 3, 25
BANDS = {
    "acceptable": "ok",
    "conditional": "watch",
    "unacceptable": "out",
    "capable": "ok",
    "not capable": "out",
}


def _noise(rng: np.random.Generator, n: int) -> np.ndarray:
    dev = np.zeros((n, len(NAMES), 3))
    for k, name in enumerate(NAMES):
        for a, axis in enumerate("xyz"):
            if axis not in DATUM.get(name, ""):
                dev[:, k, a] = EV[name] * rng.standard_normal(n)
    return dev


@pytest.fixture(scope="module")
def seeded(live_server: LiveServer) -> tuple[LiveServer, str, int, int]:
    rng = np.random.default_rng(21)
    parts = 0.3 * rng.standard_normal((PARTS, 1, len(NAMES), 3))
    for k, name in enumerate(NAMES):
        for a, axis in enumerate("xyz"):
            if axis in DATUM.get(name, ""):
                parts[:, :, k, a] = 0.0
    grr_dev = (_noise(rng, PARTS * REPEATS).reshape(PARTS, REPEATS, -1, 3) + parts).reshape(
        PARTS * REPEATS, len(NAMES), 3
    )
    names = [(f"PART{i}", c) for i in range(PARTS) for c in range(1, REPEATS + 1)]
    names += [("MASTER", c) for c in range(1, MASTER + 1)]
    dev = np.concatenate([grr_dev, _noise(rng, MASTER)])
    with transaction(live_server.app.state.sessionmaker) as session:
        station, points, cals = stored_station(session)
        insert_products(session, station, points, cals, dev, names=names)
        reference = {
            p.name: [p.nominal_x + 0.002, p.nominal_y, p.nominal_z - 0.003] for p in points
        }
        type1 = msa.create_study(
            session, station.name, "qe", "type1", serial="MASTER", reference_mm=reference
        ).id
        grr = msa.create_study(
            session, station.name, "qe", "grr", serials=[f"PART{i}" for i in range(PARTS)]
        ).id
        key = create_key(session, "quality")[1]
    return live_server, key, type1, grr


def _answer(server: LiveServer, key: str, study_id: int) -> dict[str, Any]:
    with server.client(key) as client:
        response = client.get(f"/api/v1/stations/test_cell/msa-studies/{study_id}")
    assert response.status_code == 200, response.text
    answer: dict[str, Any] = response.json()
    return answer


def _rows(page: Page) -> list[dict[str, str]]:
    found: list[dict[str, str]] = page.eval_on_selector_all(
        "#msa-table tbody tr",
        "rows => rows.map(r => Object.fromEntries([...r.cells].map(c => [c.dataset.col,"
        " c.textContent]).concat([['class', r.className]])))",
    )
    return found


def _open(page: Page, server: LiveServer, key: str) -> None:
    page.goto(f"{server.url}/dashboard/")
    page.fill("#key", key)
    page.click("#sign-in-button")
    page.wait_for_selector('#view[data-view="overview"][data-ready="true"]', timeout=TIMEOUT_MS)
    page.click('#tabs a[data-tab="msa"]')
    page.wait_for_selector('#view[data-view="msa"][data-ready="true"]', timeout=TIMEOUT_MS)


def _shown(value: str, expected: float, digits: int) -> bool:
    return abs(float(value) - expected) <= 0.5 * 10**-digits + 1e-12


def test_msa_view_shows_the_verdicts_worst_first(
    page: Page, seeded: tuple[LiveServer, str, int, int]
) -> None:
    server, key, type1_id, grr_id = seeded
    _open(page, server, key)
    grr = _answer(server, key, grr_id)
    # The latest study first: the R&R, its worst verdict.
    expect(page.locator("#msa-study")).to_have_value(str(grr_id))
    assert grr["verdict"] == "unacceptable"
    expect(page.locator("#msa-verdict")).to_have_attribute("data-verdict", "unacceptable")
    expect(page.locator("#msa-verdict")).to_have_class("card band-out")
    rows = _rows(page)
    assert len(rows) == len(grr["vectors"]) == 18
    verdicts = set()
    for row, vector in zip(rows, grr["vectors"], strict=True):
        assert (row["point"], row["axis"]) == (vector["point"], vector["axis"])
        if vector["datum"]:
            assert row["verdict"] == "datum" and row["class"] == "row-none"
            continue
        verdicts.add(vector["verdict"])
        assert row["verdict"] == vector["verdict"]
        assert row["class"] == f"row-{BANDS[vector['verdict']]}"
        assert _shown(row["grr_tol"], vector["grr_percent_tolerance"], 1)
        assert _shown(row["ev"], vector["ev_mm"], 4)
        assert _shown(row["pv"], vector["pv_mm"], 4)
        assert row["ndc"] == str(vector["ndc"])
    assert verdicts == {"acceptable", "conditional", "unacceptable"}
    # Worst first: P03 on top, the datums last.
    assert rows[0]["point"] == "P03" and rows[0]["verdict"] == "unacceptable"
    assert [r["verdict"] == "datum" for r in rows] == sorted(r["verdict"] == "datum" for r in rows)
    by_point = {(r["point"], r["axis"]): r["verdict"] for r in rows}
    assert {by_point[("P01", a)] for a in "xyz"} == {"acceptable"}
    assert {by_point[("P02", a)] for a in "xyz"} == {"conditional"}
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / "msa-grr.png"), full_page=True)

    # The points filter applies to the view.
    page.select_option("#f-points", ["P02"])
    page.click("#apply")
    page.wait_for_selector('#view[data-view="msa"][data-ready="true"]', timeout=TIMEOUT_MS)
    p02 = [(v["point"], v["axis"]) for v in grr["vectors"] if v["point"] == "P02"]
    assert [(r["point"], r["axis"]) for r in _rows(page)] == p02  # still worst first
    assert sorted(a for _, a in p02) == ["x", "y", "z"]

    # The other study: Type 1, Cg and Cgk.
    page.select_option("#f-points", [])
    page.click("#apply")
    page.wait_for_selector('#view[data-view="msa"][data-ready="true"]', timeout=TIMEOUT_MS)
    page.select_option("#msa-study", str(type1_id))
    expect(page.locator("#msa-body th[data-col='cgk']")).to_be_visible()
    type1 = _answer(server, key, type1_id)
    expect(page.locator("#msa-verdict")).to_have_attribute("data-verdict", type1["verdict"])
    rows = _rows(page)
    assert len(rows) == 18
    for row, vector in zip(rows, type1["vectors"], strict=True):
        assert (row["point"], row["axis"]) == (vector["point"], vector["axis"])
        if vector["verdict"] is None:
            continue
        assert _shown(row["cg"], vector["cg"], 2) and _shown(row["cgk"], vector["cgk"], 2)
        assert row["class"] == f"row-{BANDS[vector['verdict']]}"
    page.screenshot(path=str(SCREENSHOTS / "msa-type1.png"), full_page=True)
