"""The quality dashboard end to end in headless Chromium, on a live API with seeded truth.

The store: the synthetic six-point station (tests/services/station_builder.py) with its
true calibrations; 40 products posted by the PLC key through the API with seeded
deviations (P02 y drifts by +0.8 mm over the last ten; product SN0005 is NOK in P01 x);
S3 recalibrated after product 20; S4's calibration made 120 days ago. In the browser:
sign in (refusals first), import the CMM CSV, compute and activate an offset set, and
read every view, checking each number on the page against the API's answer for the
same filters. Screenshots of every view go to artifacts/screenshots/dashboard/.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from playwright.sync_api import FilePayload, Page, expect

from backend.services.keys import create_key
from db.session import transaction
from tests.frontend.conftest import SCREENSHOTS, TIMEOUT_MS, LiveServer
from tests.services.station_builder import FLEXIBLE, POINTS, STATIONARY, readings, station_yaml
from tests.services.station_builder import truth as station_truth
from tests.utils.seed import put_in_force

pytestmark = pytest.mark.browser

STATION = "test_cell"
START = datetime(2026, 3, 1, tzinfo=UTC)
EVERY = timedelta(hours=6)
N_FIRST = 40
N_AFTER = 6
CMM_EVERY = 4
NOMINAL = {p[0]: np.array(p[2]) for p in POINTS}
MEASURED = ("P01", "P02", "P03")
#: The hybrid reads this much more than the CMM (mm): the systematic error of section 4.3.
HYBRID_BIAS = {"P01": (0.2, -0.1, 0.05), "P02": (0.05, 0.12, -0.08), "P03": (-0.1, 0.1, 0.15)}


def serial(i: int) -> str:
    return f"SN{i:04d}"


@dataclass
class Seeded:
    server: LiveServer
    keys: dict[str, str]
    deviation: dict[int, dict[str, np.ndarray]]
    cmm_csv: str
    s3_old: int
    s3_new: int


def _deviations(rng: np.random.Generator, i: int) -> dict[str, np.ndarray]:
    dev = {name: np.array(HYBRID_BIAS[name]) + rng.normal(0.0, 0.05, 3) for name in MEASURED}
    if i >= N_FIRST - 10:
        dev["P02"][1] += 0.8
    if i == 5:
        dev["P01"][0] = 1.3  # beyond the 1.0 mm tolerance: NOK
    return dev


def _post(server: LiveServer, key: str, truth: Any, i: int, dev: dict[str, np.ndarray]) -> None:
    body = {
        "station": STATION,
        "cycle": 1,
        "measured_at": (START + i * EVERY).isoformat(),
        "readings": readings(
            truth, {k: (float(v[0]), float(v[1]), float(v[2])) for k, v in dev.items()}
        ),
    }
    with server.client(key) as plc:
        response = plc.post(f"/api/v1/products/{serial(i)}/measurements", json=body)
    assert response.status_code == 201, response.text


@pytest.fixture(scope="module")
def seeded(live_server: LiveServer) -> Seeded:
    factory = live_server.app.state.sessionmaker
    with transaction(factory) as session:
        keys = {
            role: create_key(session, role, name=f"{role} tester")[1]
            for role in ("admin", "quality", "technician", "plc")
        }
    with live_server.client(keys["admin"]) as admin:
        response = admin.post(
            "/api/v1/stations",
            content=station_yaml(STATION),
            headers={"Content-Type": "application/yaml"},
        )
        assert response.status_code == 201, response.text
    truth = station_truth()
    poses = {FLEXIBLE: truth.T_flange_sensor, **truth.T_base_sensor}

    def calibrate(name: str, age: timedelta | None = None) -> int:
        with transaction(factory) as session:
            return put_in_force(
                session, STATION, name, poses[name], who="seed", reason="ground truth", age=age
            )

    s3_old = 0
    for name in (FLEXIBLE, *STATIONARY):
        made = calibrate(name, timedelta(days=120) if name == "S4" else None)
        s3_old = made if name == "S3" else s3_old

    rng = np.random.default_rng(8)
    deviation: dict[int, dict[str, np.ndarray]] = {}
    s3_new = 0
    for i in range(N_FIRST):
        if i == 20:
            s3_new = calibrate("S3")
        deviation[i] = _deviations(rng, i)
        _post(live_server, keys["plc"], truth, i, deviation[i])

    lines = ["serial,point,x,y,z"]
    for i in range(0, N_FIRST, CMM_EVERY):
        for name in NOMINAL:
            hybrid_dev = deviation[i].get(name, np.zeros(3))
            bias = np.array(HYBRID_BIAS.get(name, (0.0, 0.0, 0.0)))
            cmm = NOMINAL[name] + hybrid_dev - bias + rng.normal(0.0, 0.02, 3)
            lines.append(f"{serial(i)},{name}," + ",".join(repr(float(v)) for v in cmm))
    return Seeded(live_server, keys, deviation, "\n".join(lines) + "\n", s3_old, s3_new)


def _dfq(deviation: dict[int, dict[str, np.ndarray]]) -> str:
    """A Q-DAS DFQ file of CMM results for products 40 and 44 (K-field form)."""
    names = [(name, axis) for name in NOMINAL for axis in "xyz"]
    lines = [f"K0100 {len(names)}", f"K1001 {STATION}"]
    for n, (name, axis) in enumerate(names, start=1):
        lines += [f"K2001/{n} {n}", f"K2002/{n} {name}.{axis}"]
    for i in (N_FIRST, N_FIRST + 4):
        for n, (name, axis) in enumerate(names, start=1):
            k = "xyz".index(axis)
            hybrid = deviation[i].get(name, np.zeros(3))[k]
            bias = HYBRID_BIAS.get(name, (0.0, 0.0, 0.0))[k]
            lines.append(f"K0001/{n} {float(NOMINAL[name][k] + hybrid - bias)!r}")
        lines.append(f"K0014 {serial(i)}")
    return "\n".join(lines) + "\n"


def shoot(page: Page, name: str) -> None:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SCREENSHOTS / f"{name}.png"), full_page=True)


def wait_view(page: Page, view: str) -> None:
    page.wait_for_selector(f'#view[data-view="{view}"][data-ready="true"]', timeout=TIMEOUT_MS)


def open_view(page: Page, view: str) -> None:
    page.click(f'#tabs a[data-tab="{view}"]')
    wait_view(page, view)


def show_vector(page: Page, view: str, point: str, axis: str, drawn: str) -> None:
    """Open ``view`` on one point's axis and wait for the chart ``drawn`` selects."""
    open_view(page, view)
    page.select_option("#v-point", point)
    page.select_option("#v-axis", axis)
    page.wait_for_selector(drawn)


def apply(page: Page, view: str) -> None:
    page.click("#apply")
    wait_view(page, view)


def number(text: str) -> float | None:
    text = text.strip().replace("−", "-").rstrip("%").strip()
    return None if text in {"–", ""} else float(text)


def same(text: str, value: float | None, digits: int = 4) -> bool:
    """The page's rounded ``text`` shows ``value`` (to half a unit of its last digit)."""
    shown = number(text)
    if value is None or shown is None:
        return shown is None and value is None
    return abs(shown - value) <= 0.5 * 10**-digits + 1e-12


def cells(page: Page, selector: str) -> list[list[str]]:
    rows: list[list[str]] = page.eval_on_selector_all(
        f"{selector} tbody tr", "rows => rows.map(r => [...r.cells].map(c => c.textContent))"
    )
    return rows


def summary(page: Page, selector: str) -> dict[str, str]:
    found: dict[str, str] = page.eval_on_selector_all(
        f"{selector} dd",
        "dds => Object.fromEntries(dds.map(d => [d.dataset.key, d.textContent]))",
    )
    return found


@pytest.fixture
def signed_in(page: Page, seeded: Seeded) -> Iterator[Page]:
    page.goto(f"{seeded.server.url}/dashboard")
    page.fill("#key", seeded.keys["quality"])
    page.click("#sign-in-button")
    wait_view(page, "overview")
    yield page


def test_sign_in_refuses_other_keys(page: Page, seeded: Seeded) -> None:
    page.goto(f"{seeded.server.url}/dashboard")
    shoot(page, "00_sign_in")
    page.fill("#key", "hvi_not_a_key")
    page.click("#sign-in-button")
    expect(page.locator("#sign-in-error")).to_have_text("Unknown or revoked key.")
    page.fill("#key", seeded.keys["plc"])
    page.click("#sign-in-button")
    expect(page.locator("#sign-in-error")).to_contain_text("sign in with a quality key")
    expect(page.locator("#app")).to_be_hidden()


def test_dashboard_end_to_end(signed_in: Page, seeded: Seeded) -> None:
    page = signed_in
    api = seeded.server.client(seeded.keys["quality"])
    base = f"/api/v1/dashboards/{STATION}"

    # --- Overview: counts, what is in force, warnings (old S4 calibration, P02 y drift).
    expect(page.locator("#who")).to_have_text("quality tester (quality)")
    overview = api.get(f"{base}/overview", params={"recent": 10}).json()
    page.fill("#recent", "10")
    page.click("#overview-body >> xpath=.. >> button[type=submit]")
    page.wait_for_selector('#overview-body[data-loaded="90/10"]')
    assert overview["products"] == N_FIRST
    assert overview["nok"] >= 1
    assert page.inner_text("#card-products") == str(N_FIRST)
    assert page.inner_text("#card-nok") == str(overview["nok"])
    assert same(page.inner_text("#card-ok-rate"), 100 * overview["ok_rate"], 2)
    warnings = page.eval_on_selector_all(
        "#warnings li.warning", "items => items.map(i => [i.dataset.kind, i.textContent])"
    )
    assert warnings == [[w["kind"], w["message"]] for w in overview["warnings"]]
    kinds = {
        (w["kind"], w.get("sensor") or w.get("point"), w.get("axis")) for w in overview["warnings"]
    }
    assert ("calibration_age", "S4", None) in kinds
    assert ("drift", "P02", "y") in kinds
    assert not any(k[0] == "drift" and k[1] != "P02" for k in kinds)
    latest = cells(page, "#latest-products")
    assert [r[0] for r in latest] == [serial(i) for i in range(N_FIRST - 1, N_FIRST - 11, -1)]
    calibration_rows = {r[0]: r for r in cells(page, "#active-calibrations")}
    assert calibration_rows["S3"][1] == f"#{seeded.s3_new}"
    shoot(page, "01_overview")

    # --- CMM: import the CSV file, compute an offset set from the CMM'd products, activate.
    open_view(page, "cmm")
    page.set_input_files(
        "#cmm-file",
        files=[FilePayload(name="cmm.csv", mimeType="text/csv", buffer=seeded.cmm_csv.encode())],
    )
    page.click("#cmm-import-button")
    n_cmm = N_FIRST // CMM_EVERY
    expect(page.locator("#cmm-result")).to_have_text(
        f"Imported {n_cmm * len(NOMINAL)} point results of {n_cmm} products (0 already stored)."
    )
    # The chooser lists the products that have CMM results now.
    expect(page.locator("#cmm-products tbody tr")).to_have_count(n_cmm)
    page.fill("#offset-note", "first ten CMM products")
    page.click("#compute-offsets")
    expect(page.locator("#offset-result")).to_contain_text(f"computed from {n_cmm} products")
    offset_set = api.get(f"/api/v1/stations/{STATION}/offset-sets").json()["data"][-1]
    shown = {r[0]: r[1:] for r in cells(page, f"#offsets-{offset_set['id']}")}
    for point, d in offset_set["offsets_mm"].items():
        assert all(same(t, v) for t, v in zip(shown[point], d, strict=True))
    # Eq. 24: the offset is the mean of CMM minus hybrid, here about -bias.
    assert offset_set["offsets_mm"]["P01"][0] == pytest.approx(-0.2, abs=0.03)
    shoot(page, "07_cmm")
    # without a reason it is refused on the page; with one it asks to confirm
    page.click(f'button.activate[data-id="{offset_set["id"]}"]')
    expect(page.locator("#activate-result")).to_contain_text("Say why the offset set")
    assert page.locator("#activate-confirm").is_hidden()
    page.fill("#activate-why", "CMM study of March")
    page.click(f'button.activate[data-id="{offset_set["id"]}"]')
    expect(page.locator("#activate-confirm")).to_contain_text("CMM study of March")
    page.click("#cancel-activate")
    assert not api.get(f"/api/v1/stations/{STATION}/offset-sets").json()["data"][-1]["active"]
    page.click(f'button.activate[data-id="{offset_set["id"]}"]')
    page.click("#confirm-activate")
    expect(page.locator("#activate-result")).to_contain_text(
        f"Offset set #{offset_set['id']} is in force"
    )
    # the filters' offset-set list is current without a reload
    expect(page.locator("#f-offset-set")).to_contain_text(f"#{offset_set['id']}")
    expect(page.locator("#f-offset-set")).to_contain_text("(active)")
    truth = station_truth()
    rng = np.random.default_rng(9)
    after = {i: _deviations(rng, i) for i in range(N_FIRST, N_FIRST + N_AFTER)}
    for i, dev in after.items():
        _post(seeded.server, seeded.keys["plc"], truth, i, dev)
    # Their CMM results come as a Q-DAS DFQ file.
    page.set_input_files(
        "#cmm-file",
        files=[FilePayload(name="after.dfq", mimeType="text/plain", buffer=_dfq(after).encode())],
    )
    page.click("#cmm-import-button")
    expect(page.locator("#cmm-result")).to_have_text(
        f"Imported {2 * len(NOMINAL)} point results of 2 products (0 already stored)."
    )
    with seeded.server.client(seeded.keys["quality"]) as quality:
        stored = quality.get(f"/api/v1/dashboards/{STATION}/products", params={"cmm_only": True})
    assert [p["serial"] for p in stored.json()["data"][:2]] == [serial(44), serial(40)]

    # --- Filters: a time range, a product range, an offset set, a calibration.
    open_view(page, "overview")
    page.fill("#f-start", "2026-03-02T00:00")
    page.fill("#f-end", "2026-03-04T00:00")
    apply(page, "overview")
    expect(page.locator("#window")).to_have_attribute("data-products", "8")
    assert page.inner_text("#card-products") == "8"
    page.fill("#f-start", "")
    page.fill("#f-end", "")
    page.fill("#f-first", "SN9999")
    page.click("#apply")
    page.wait_for_selector('#view[data-ready="error"]')
    expect(page.locator("#error")).to_have_text(
        "no product 'SN9999' on this station (first_serial)"
    )
    page.fill("#f-first", serial(8))
    page.fill("#f-last", serial(19))
    apply(page, "overview")
    expect(page.locator("#window")).to_have_attribute("data-products", "12")
    assert page.inner_text("#card-products") == "12"
    page.fill("#f-first", "")
    page.fill("#f-last", "")
    page.click("#reset")
    wait_view(page, "overview")
    page.select_option("#f-offset-set", str(offset_set["id"]))
    apply(page, "overview")
    expect(page.locator("#window")).to_have_attribute("data-products", str(N_AFTER))
    page.select_option("#f-offset-set", "")
    page.select_option("#f-calibration", str(seeded.s3_old))
    apply(page, "overview")
    expect(page.locator("#window")).to_have_attribute("data-products", "20")
    window = api.get(f"{base}/window", params={"calibration": seeded.s3_old}).json()
    assert window["products"] == 20 and window["other"] == 0
    page.select_option("#f-calibration", "")
    apply(page, "overview")
    # An activation made elsewhere (the wizard's) shows at the next Apply, no reload: S3's
    # old calibration back in force, then the new one again.
    label = f'#f-calibration option[value="{seeded.s3_old}"]'
    assert "(active)" not in page.text_content(label)
    with seeded.server.client(seeded.keys["technician"]) as tech:
        back = tech.post(
            f"/api/v1/calibrations/{seeded.s3_old}/activate", json={"why": "test: stale list"}
        )
        assert back.status_code == 200, back.text
        apply(page, "overview")
        expect(page.locator(label)).to_contain_text("(active)")
        again = tech.post(
            f"/api/v1/calibrations/{seeded.s3_new}/activate", json={"why": "test: stale list"}
        )
        assert again.status_code == 200, again.text
    apply(page, "overview")
    expect(page.locator(label)).not_to_contain_text("(active)")

    # --- Point table over the products before the offset set: every number equals the API's.
    last = serial(N_FIRST - 1)
    page.fill("#f-last", last)
    open_view(page, "points")
    apply(page, "points")
    params = api.get(f"{base}/window", params={"last_serial": last}).json()
    params = {k: params[k] for k in ("start", "end") if params[k] is not None}
    stats = api.get(f"{base}/points", params=params).json()["data"]
    corr = api.get(f"{base}/correlation", params=params).json()
    by_vector = {(v["point"], v["axis"]): v for v in corr["per_vector"]}
    rows = cells(page, "#point-table")
    assert len(rows) == len(POINTS) * 3
    page_rows = {(r[0], r[1]): r for r in rows}
    for point in stats:
        for axis in point["axes"]:
            r = page_rows[(point["point"], axis["axis"])]
            assert int(r[2]) == point["n"] == N_FIRST
            assert int(r[3]) == point["nok"]
            assert same(r[4], axis["mean_deviation_mm"])
            assert same(r[5], axis["std_mm"])
            assert same(r[6], axis["min_mm"])
            assert same(r[7], axis["max_mm"])
            if axis["datum"]:  # fixed by the 3-2-1 frame: no capability
                assert r[9] == r[10] == "datum" and point["point"] in ("A", "B", "C")
            else:
                assert same(r[9], axis["cp"], 2) and same(r[10], axis["cpk"], 2)
            v = by_vector[(point["point"], axis["axis"])]
            assert same(r[11], v["mean_deviation_mm"])
            assert same(r[12], v["correlation"])
            assert same(r[13], v["lilliefors_p"])
    datums = sorted((p["point"], a["axis"]) for p in stats for a in p["axes"] if a["datum"])
    # the 3-2-1 rule fixes 6 of them; the store's locating points are seeded at nominal
    assert len(datums) >= 6 and {p for p, _ in datums} == {"A", "B", "C"}
    # The CMM deviation recovers the hybrid's bias.
    assert by_vector[("P03", "z")]["mean_deviation_mm"] == pytest.approx(0.15, abs=0.02)
    # Sorting by Cpk puts the drifting P02 y first.
    page.click('#point-table th[data-col="cpk"]')
    first = cells(page, "#point-table")[0]
    assert (first[0], first[1]) == ("P02", "y")
    assert page.get_attribute('#point-table tbody tr:first-child td[data-col="cpk"]', "class") in {
        "band-out",
        "band-watch",
    }
    shoot(page, "02_point_table")

    # Points and axis filters choose rows.
    page.select_option("#f-points", ["P01", "P03"])
    page.select_option("#f-axis", "z")
    apply(page, "points")
    assert [(r[0], r[1]) for r in cells(page, "#point-table")] == [("P01", "z"), ("P03", "z")]
    page.select_option("#f-points", [])
    page.select_option("#f-axis", "")
    apply(page, "points")

    # --- Table 1.
    open_view(page, "table1")
    table1 = cells(page, "#table1")
    for k, row in enumerate(table1):
        assert int(row[1]) == corr["deviation_bins"][k]["count"]
        assert same(row[2], 100 * corr["deviation_bins"][k]["rate"], 2)
        assert int(row[4]) == corr["correlation_bins"][k]["count"]
        assert same(row[5], 100 * corr["correlation_bins"][k]["rate"], 2)
    assert sum(int(r[1]) for r in table1) == len(POINTS) * 3
    shoot(page, "03_table1")

    # --- Trend of P02 y: the individuals chart and its limits.
    show_vector(page, "trend", "P02", "y", '#trend-chart[data-drawn="P02.y"] .main-svg')
    ind = api.get(f"{base}/individuals", params={**params, "point": "P02", "axis": "y"}).json()
    shown_trend = summary(page, "#trend-summary")
    assert int(shown_trend["n"]) == ind["n"] == N_FIRST
    for key, name in [
        ("centre (mm)", "centre_mm"),
        ("mean moving range (mm)", "moving_range_mm"),
        ("UCL (mm)", "ucl_mm"),
        ("LCL (mm)", "lcl_mm"),
    ]:
        assert same(shown_trend[key], ind[name]), key
    y = np.array([seeded.deviation[i]["P02"][1] for i in range(N_FIRST)])
    assert ind["centre_mm"] == pytest.approx(y.mean(), abs=1e-6)
    moving = np.abs(np.diff(y)).mean()
    assert ind["ucl_mm"] == pytest.approx(y.mean() + 3 * moving / 1.128, abs=1e-6)
    lines = page.evaluate(
        "() => document.getElementById('trend-chart').layout.shapes.map(s => s.y0)"
    )
    limits = [ind["centre_mm"], ind["ucl_mm"], ind["lcl_mm"], 1.0, -1.0]
    assert lines == pytest.approx(limits, abs=1e-12)
    drawn = page.evaluate("() => document.getElementById('trend-chart').data[0].y")
    assert drawn == pytest.approx(y.tolist(), abs=1e-9)
    days = api.get(f"{base}/trend", params={**params, "point": "P02", "bucket": "day"}).json()
    daily = page.evaluate("() => document.getElementById('daily-chart').data[0].y")
    assert len(daily) == 10  # 40 products, four a day
    assert daily == pytest.approx([b["mean_deviation_mm"][1] for b in days["data"]], abs=1e-12)
    # the moving-range chart below it, and the points at which a run rule fires, ringed
    ranges = page.evaluate("() => document.getElementById('mr-chart').data[0].y")
    assert ranges == pytest.approx(np.abs(np.diff(y)).tolist(), abs=1e-9)
    mr_lines = page.evaluate(
        "() => document.getElementById('mr-chart').layout.shapes.map(s => s.y0)"
    )
    assert mr_lines == pytest.approx([moving, 3.267 * moving], abs=1e-6)
    assert ind["mr_ucl_mm"] == pytest.approx(3.267 * moving, abs=1e-6)
    ringed = page.evaluate("() => document.getElementById('trend-chart').data[1].x.length")
    assert ringed == len({i for points in ind["rule_points"].values() for i in points})
    assert shown_trend["run rules fired"] == (", ".join(ind["rule_points"]) or "none")
    shoot(page, "04_trend")

    # --- Drill-down: a point of the trend opens its product, P02 marked; a row of the point
    # table opens its trend; the chosen point is carried from view to view.
    page.evaluate(
        "() => document.getElementById('trend-chart')"
        ".emit('plotly_click', {points: [{curveNumber: 0, pointIndex: 3}]})"
    )
    wait_view(page, "product")
    (one,) = api.get(f"/api/v1/products/{ind['serials'][3]}", params={"station": STATION}).json()
    shown_product = summary(page, "#product-summary")
    assert shown_product["result"] == ("OK" if one["ok"] else "NOK")
    nok = sum(not q["ok"] for q in one["points"])
    assert shown_product["NOK points"] == f"{nok} of {len(POINTS)}"
    assert shown_product["calibrations"] == ", ".join(
        f"{k} #{v}" for k, v in one["calibration_ids"].items()
    )
    product_rows = cells(page, "#product-points")
    assert [r[0] for r in product_rows] == [q["point"] for q in one["points"]]
    for r, q in zip(product_rows, one["points"], strict=True):
        assert all(same(t, v) for t, v in zip(r[1:4], q["deviation_mm"], strict=True))
    assert page.text_content("#product-points tr.chosen td") == "P02"
    shoot(page, "04b_product")
    open_view(page, "points")
    page.click('#point-table tbody tr:has(td[data-col="point"]:text-is("P03")) >> nth=0')
    wait_view(page, "trend")
    assert page.input_value("#v-point") == "P03"
    page.wait_for_selector('#trend-chart[data-drawn^="P03."] .main-svg')
    open_view(page, "correlation")
    assert page.input_value("#v-point") == "P03"  # carried on
    # The points filter is a searchable list.
    page.fill("#f-points-search", "p0")
    hidden = page.eval_on_selector_all("#f-points option", "os => os.map(o => [o.value, o.hidden])")
    shown_points = {v for v, h in hidden if not h}
    assert shown_points == {p[0] for p in POINTS if p[0].lower().startswith("p0")}
    page.fill("#f-points-search", "")

    # --- Correlation of P01 x (Figure 6).
    histogram = '.columns[data-drawn="P01.x"] #histogram-chart .main-svg'
    show_vector(page, "correlation", "P01", "x", histogram)
    vec = api.get(f"{base}/vector", params={**params, "point": "P01", "axis": "x"}).json()
    shown_vec = summary(page, "#vector-summary")
    assert int(shown_vec["n"]) == vec["n"] == n_cmm
    assert same(shown_vec["Pearson r"], by_vector[("P01", "x")]["correlation"])
    assert same(shown_vec["Pearson r"], vec["correlation"])
    assert same(shown_vec["mean deviation (mm)"], by_vector[("P01", "x")]["mean_deviation_mm"])
    assert same(shown_vec["std deviation (mm)"], vec["std_deviation_mm"])
    assert same(shown_vec["Lilliefors D"], vec["lilliefors_d"])
    assert same(shown_vec["Lilliefors p"], vec["lilliefors_p"])
    # The vector's Lilliefors (engine, exact normal CDF) is the dashboard's (SQL, A&S 26.2.17).
    assert vec["lilliefors_d"] == pytest.approx(by_vector[("P01", "x")]["lilliefors_d"], abs=1e-6)
    assert vec["lilliefors_p"] == pytest.approx(by_vector[("P01", "x")]["lilliefors_p"], abs=1e-5)
    assert same(shown_vec["slope"], vec["slope"])
    title = page.text_content("#scatter-chart .gtitle") or ""
    assert re.search(r"r = (-?\d\.\d{4})", title)
    shoot(page, "05_correlation")

    # --- Panel map: one marker per point, coloured by the mean deviation in z.
    page.select_option("#f-axis", "z")
    open_view(page, "map")
    apply(page, "map")
    page.wait_for_selector(f'#map-chart[data-drawn="{len(POINTS)}"] .main-svg')
    colours = page.evaluate("() => document.getElementById('map-chart').data[1].marker.color")
    expected = [p["axes"][2]["mean_deviation_mm"] for p in stats]
    assert colours == pytest.approx(expected, abs=1e-12)
    shoot(page, "06_panel_map")
    page.select_option("#f-axis", "")

    # --- Export CSV and DFQ of the current filter.
    open_view(page, "export")
    apply(page, "export")
    with page.expect_download() as download:
        page.click("#export-csv")
    text = Path(download.value.path()).read_text(encoding="utf-8")
    # its name carries the window, UTC to the minute
    context = api.get(f"{base}/context").json()
    bounds = [
        params.get("start") or context["first_measured_at"],
        params.get("end") or context["last_measured_at"],
    ]
    stamp = "_".join(b[:16].replace("-", "").replace(":", "") for b in bounds)
    assert download.value.suggested_filename == f"{STATION}_{stamp}.csv"
    expected_csv = api.get(f"/api/v1/exports/{STATION}/products.csv", params=params).text
    assert text == expected_csv
    assert len(text.strip().splitlines()) == 1 + N_FIRST * len(POINTS)
    expect(page.locator("#export-result")).to_have_attribute(
        "data-lines", str(1 + N_FIRST * len(POINTS))
    )
    with page.expect_download() as download:
        page.click("#export-dfq")
    dfq = Path(download.value.path()).read_text(encoding="utf-8")
    assert dfq == api.get(f"/api/v1/exports/{STATION}/products.dfq", params=params).text
    shoot(page, "08_export")
    api.close()


def test_a_technician_reads_without_the_quality_actions(page: Page, seeded: Seeded) -> None:
    """docs/api.md's role table admits technicians to the dashboards, not to CMM import,
    offset sets' compute and activation, or exports: the page offers them none of those,
    and none of their requests is refused (the export buttons answered 403, issue 16)."""
    refused: list[str] = []
    page.on(
        "response",
        lambda r: refused.append(f"{r.status} {r.url}") if r.status in {401, 403} else None,
    )
    # What the technician is to see: CMM results, and an offset set not in force.
    with seeded.server.client(seeded.keys["quality"]) as quality:
        imported = quality.post(
            f"/api/v1/stations/{STATION}/cmm-results",
            params={"format": "csv"},
            content=seeded.cmm_csv.encode(),
            headers={"Content-Type": "text/plain"},
        )
        assert imported.status_code == 201, imported.text
        made = quality.post(
            f"/api/v1/stations/{STATION}/offset-sets",
            json={"serials": [serial(i) for i in range(0, N_FIRST, CMM_EVERY)], "note": "spare"},
        )
        assert made.status_code == 201, made.text
    with seeded.server.client(seeded.keys["technician"]) as technician:
        cmm_count = technician.get(
            f"/api/v1/dashboards/{STATION}/products", params={"cmm_only": True, "limit": 5000}
        ).json()["count"]
        sets = technician.get(f"/api/v1/stations/{STATION}/offset-sets").json()["count"]

    page.goto(f"{seeded.server.url}/dashboard")
    page.fill("#key", seeded.keys["technician"])
    page.click("#sign-in-button")
    wait_view(page, "overview")
    expect(page.locator("#who")).to_have_text("technician tester (technician)")
    expect(page.locator('#tabs a[data-tab="export"]')).to_be_hidden()
    for view in ("points", "table1", "trend", "correlation", "map", "cmm"):
        open_view(page, view)
    expect(page.locator(".cmm-read-only")).to_be_visible()
    expect(page.locator("#cmm-products tbody tr")).to_have_count(cmm_count)
    expect(page.locator("#offset-set-list tbody tr")).to_have_count(sets)
    for offered in ("#cmm-import", "#offset-form", "#cmm-products input", "button.activate"):
        expect(page.locator(offered)).to_have_count(0)
    shoot(page, "09_cmm_technician")
    # The export view, by its address: a note, no buttons.
    page.evaluate("() => { location.hash = 'export'; }")
    wait_view(page, "export")
    expect(page.locator(".export-refused")).to_be_visible()
    expect(page.locator("#export-csv, #export-dfq")).to_have_count(0)
    assert refused == []


def test_page_files(seeded: Seeded) -> None:
    with seeded.server.client("") as anonymous:
        page = anonymous.get("/dashboard", follow_redirects=True)
        assert page.status_code == 200 and "<title>Quality dashboard" in page.text
        bundle = anonymous.get("/dashboard/vendor/plotly.min.js")
        assert bundle.status_code == 200 and "plotly.js v" in bundle.text[:200]
        assert anonymous.get("/dashboard/%2e%2e/%2e%2e/pyproject.toml").status_code == 404
        assert anonymous.get("/dashboard/js/missing.js").status_code == 404
        assert anonymous.get(f"/api/v1/dashboards/{STATION}/context").status_code == 401
    with seeded.server.client(seeded.keys["technician"]) as technician:
        assert technician.get("/api/v1/dashboards/me").status_code == 200
        assert technician.get(f"/api/v1/dashboards/{STATION}/context").status_code == 200
