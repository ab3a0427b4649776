"""The quality dashboard over a year of one cell: API round trips and page renders.

Store: the paper's cell (58 points), 100,000 products over 2026 (one every 5.3 min), one
in twenty with CMM results, on SQLite. The rows are written straight through sqlite3
(seed data; ``bench/api.py`` times the ingest itself): per point and axis a bias, a
noise and, for a few points, a slow drift; the CMM reads the hybrid less a systematic
error. Built once into ``artifacts/bench/dashboard_year.db`` and reused.

For each view of the dashboard, over the whole year:

- ``API``: the calls the view makes, from Python over HTTP to a live uvicorn (one
  process), one after another (the page makes some in parallel);
- ``page``: in headless Chromium (DESIGN.md's launch arguments), from switching to the
  view's tab to the view drawn (its data in the DOM, plotly's charts drawn, a frame
  painted), timed in the page with ``performance.now()``: the browser's own API calls,
  JSON parsing, DOM and plotly. ``1st page`` is the first of the repeats; ``page load
  and sign-in`` runs from opening ``/dashboard`` to the first overview drawn, once
  (plotly.js then loads in the background).

Medians of 5. Target (issue 8): each view under 1 s. ``change points``: the API call
of the overview's change-point section (issue 15), which the page makes after drawing
the overview's figures.
"""

from __future__ import annotations

import sqlite3
import statistics
import time
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from playwright.sync_api import Page, sync_playwright

from backend.api.main import create_app
from backend.services.keys import create_key
from backend.services.stations import import_station, points_of, spec_from_config
from backend.settings import REPO_ROOT, Settings
from backend.station.config import load_station
from db.migrate import upgrade
from db.session import make_engine, make_sessionmaker, transaction
from tests.utils.browser import CHROMIUM, CHROMIUM_ARGS
from tests.utils.seed import put_all_in_force
from tests.utils.servers import serve

PRODUCTS = 100_000
CMM_EVERY = 20
REPEATS = 5
YEAR_START = datetime(2026, 1, 1, tzinfo=UTC)
STORE = REPO_ROOT / "artifacts" / "bench" / "dashboard_year.db"
SCREENSHOTS = REPO_ROOT / "artifacts" / "screenshots" / "dashboard"
#: Bump when the seed changes, so a cached store is rebuilt.
SEED_VERSION = "1"
FIRST_REVISION = "0001_core"
TREND_POINT = "P01"  # what the trend and correlation views draw first


def _stamp(moment: datetime) -> str:
    """SQLAlchemy's SQLite storage format of a UTC datetime."""
    return moment.strftime("%Y-%m-%d %H:%M:%S.%f")


def _build(path: Path) -> None:
    """Migrate, import the paper cell, record active calibrations, write a year of rows."""
    path.parent.mkdir(parents=True, exist_ok=True)
    for leftover in (path, path.with_suffix(".db-wal"), path.with_suffix(".db-shm")):
        leftover.unlink(missing_ok=True)
    url = f"sqlite:///{path}"
    # The rows go in at the first schema, whose tables a committed migration fixes; the
    # later migrations then add the store's per-day sums from them, as they do for any
    # store upgraded in the field.
    upgrade(url, FIRST_REVISION)
    config = load_station()
    engine = make_engine(url)
    made_at = datetime.now(UTC) - timedelta(days=100)
    with transaction(make_sessionmaker(engine)) as session:
        station = import_station(session, spec_from_config(config))
        calibration_of_sensor = put_all_in_force(
            session,
            station.id,
            lambda name: config.sensor(name).design_pose(),
            who="bench",
            reason="design pose",
            made_at=made_at,
        )
        points = points_of(session, station.id)
        station_id = station.id
        calibration_of_point = [calibration_of_sensor[p.sensor_id] for p in points]
        point_ids = [p.id for p in points]
        nominal = np.array([[p.nominal_x, p.nominal_y, p.nominal_z] for p in points])
        tolerance = np.array([[p.tol_x, p.tol_y, p.tol_z] for p in points])
    engine.dispose()

    rng = np.random.default_rng(2026)
    n_points = len(points)
    bias = rng.normal(0.0, 0.15, (n_points, 3))
    noise = rng.uniform(0.03, 0.12, (n_points, 3))
    drift = np.zeros((n_points, 3))
    drift[rng.choice(n_points, 4, replace=False), 2] = rng.uniform(0.3, 0.6, 4)
    cmm_error = rng.normal(0.1, 0.08, (n_points, 3))
    step = timedelta(days=365) / PRODUCTS

    connection = sqlite3.connect(path)
    connection.execute("PRAGMA synchronous=OFF")
    cursor = connection.cursor()
    product_sql = (
        "INSERT INTO products (id, station_id, serial, cycle, measured_at, received_at, ok, "
        "T_work_base, rps_residuals, calibration_ids, offset_set_id, raw, request_hash) "
        "VALUES (?, ?, ?, 1, ?, ?, ?, ?, '{}', '{}', NULL, '{}', ?)"
    )
    axes = ("x", "y", "z")
    values = ", ".join(
        f"{kind}_{a}" for kind in ("raw", "base", "work", "comp", "dev") for a in axes
    )
    point_sql = (
        f"INSERT INTO point_measurements (product_id, point_id, measured_at, calibration_id, "
        f"{values}, ok) VALUES ({', '.join(['?'] * 20)})"
    )
    cmm_sql = (
        "INSERT INTO cmm_results (product_id, point_id, x, y, z, source, imported_at) "
        "VALUES (?, ?, ?, ?, ?, 'bench', ?)"
    )
    identity = "[[1.0,0.0,0.0,0.0],[0.0,1.0,0.0,0.0],[0.0,0.0,1.0,0.0],[0.0,0.0,0.0,1.0]]"
    batch = 5000
    for first in range(0, PRODUCTS, batch):
        n = min(batch, PRODUCTS - first)
        index = np.arange(first, first + n)
        season = np.sin(2 * np.pi * index / PRODUCTS)[:, None, None]
        dev = bias + season * drift + noise * rng.standard_normal((n, n_points, 3))
        comp = nominal + dev
        ok = np.all(np.abs(dev) <= tolerance, axis=2)
        moments = [_stamp(YEAR_START + int(i) * step) for i in index]
        cursor.executemany(
            product_sql,
            [
                (
                    int(i) + 1,
                    station_id,
                    f"Y{int(i):07d}",
                    moments[j],
                    moments[j],
                    bool(ok[j].all()),
                    identity,
                    "0" * 64,
                )
                for j, i in enumerate(index)
            ],
        )
        comp_list = comp.tolist()
        dev_list = dev.tolist()
        ok_list = ok.tolist()
        cursor.executemany(
            point_sql,
            (
                (
                    int(i) + 1,
                    point_ids[k],
                    moments[j],
                    calibration_of_point[k],
                    *comp_list[j][k],
                    *comp_list[j][k],
                    *comp_list[j][k],
                    *comp_list[j][k],
                    *dev_list[j][k],
                    ok_list[j][k],
                )
                for j, i in enumerate(index)
                for k in range(n_points)
            ),
        )
        sampled = [j for j, i in enumerate(index) if i % CMM_EVERY == 0]
        cmm = comp[sampled] - cmm_error + rng.normal(0.0, 0.03, (len(sampled), n_points, 3))
        cursor.executemany(
            cmm_sql,
            (
                (int(index[j]) + 1, point_ids[k], *cmm[s, k].tolist(), moments[j])
                for s, j in enumerate(sampled)
                for k in range(n_points)
            ),
        )
        connection.commit()
    connection.close()
    upgrade(url)
    connection = sqlite3.connect(path)
    connection.execute("ANALYZE")
    connection.execute("CREATE TABLE bench_seed (version TEXT)")
    connection.execute("INSERT INTO bench_seed VALUES (?)", (SEED_VERSION,))
    connection.commit()
    connection.close()


def _store() -> Path:
    """The year's store, built when missing or from another seed."""
    if STORE.exists():
        try:
            with sqlite3.connect(STORE) as connection:
                version = connection.execute("SELECT version FROM bench_seed").fetchone()
            if version == (SEED_VERSION,):
                return STORE
        except sqlite3.Error:
            pass
    start = time.perf_counter()
    print(f"building {STORE.relative_to(REPO_ROOT)} ...", flush=True)
    _build(STORE)
    print(f"built in {time.perf_counter() - start:.0f} s", flush=True)
    return STORE


@contextmanager
def _server(url: str) -> Iterator[tuple[str, Any]]:
    app = create_app(Settings(DATABASE_URL=url))  # type: ignore[call-arg]
    try:
        for base in serve(app):
            yield base, app
    finally:
        app.state.engine.dispose()


def _view_calls(station: str) -> dict[str, list[tuple[str, dict[str, Any]]]]:
    """The API calls each view makes (a year: no filters)."""
    base = f"/api/v1/dashboards/{station}"
    return {
        "page load and sign-in": [
            ("/api/v1/dashboards/me", {}),
            ("/api/v1/stations", {}),
            (f"{base}/context", {}),
            (f"{base}/products", {"limit": 200}),
            (f"{base}/window", {}),
            (f"{base}/overview", {"max_calibration_age_days": 90, "recent": 20}),
        ],
        "overview": [(f"{base}/overview", {"max_calibration_age_days": 90, "recent": 20})],
        "points": [(f"{base}/points", {}), (f"{base}/correlation", {})],
        "table1": [(f"{base}/correlation", {})],
        "trend": [
            (f"{base}/individuals", {"point": TREND_POINT, "axis": "z", "limit": 2000}),
            (f"{base}/trend", {"point": TREND_POINT, "bucket": "day"}),
        ],
        "correlation": [(f"{base}/vector", {"point": TREND_POINT, "axis": "z"})],
        "map": [(f"{base}/points", {})],
        # the overview's "has a sensor moved?" section, loaded after the overview's figures
        "change points": [(f"{base}/change-points", {})],
    }


def _time_api(client: httpx.Client, calls: list[tuple[str, dict[str, Any]]]) -> float:
    times = []
    for _ in range(REPEATS):
        start = time.perf_counter()
        for path, params in calls:
            response = client.get(path, params=params)
            response.raise_for_status()
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times)


SWITCH_JS = """
async (view) => {
  const root = document.getElementById('view');
  const drawn = (name) => new Promise((resolve) => {
    const done = () => root.dataset.view === name && root.dataset.ready === 'true';
    if (done()) { resolve(); return; }
    const watch = new MutationObserver(() => {
      if (done()) { watch.disconnect(); resolve(); }
      if (root.dataset.ready === 'error') { watch.disconnect(); resolve(); }
    });
    watch.observe(root, { attributes: true });
  });
  location.hash = '#export';
  await drawn('export');
  const start = performance.now();
  location.hash = '#' + view;
  await drawn(view);
  await new Promise((resolve) => requestAnimationFrame(() => requestAnimationFrame(resolve)));
  if (root.dataset.ready !== 'true') throw new Error(document.getElementById('error').textContent);
  return performance.now() - start;
}
"""


def _time_page(page: Page, view: str) -> tuple[float, float]:
    """(median, first) of switching to ``view``; the first chart view loads plotly.js."""
    times = [float(page.evaluate(SWITCH_JS, view)) for _ in range(REPEATS)]
    return statistics.median(times), times[0]


def main() -> None:
    path = _store()
    url = f"sqlite:///{path}"
    upgrade(url)  # a store cached by an older version gets the newer migrations
    engine = make_engine(url)
    with transaction(make_sessionmaker(engine)) as session:
        key = create_key(session, "quality", name="bench")[1]
    engine.dispose()
    station = load_station().name
    print(
        f"dashboard over {PRODUCTS:,} products x 58 points (a year of one cell, SQLite), "
        f"median of {REPEATS}, ms; target < 1000 per view"
    )
    print(f"{'view':<26} {'API ms':>9} {'page ms':>9} {'1st page':>9}", flush=True)
    calls = _view_calls(station)
    with (
        _server(url) as (base_url, _app),
        httpx.Client(base_url=base_url, headers={"X-API-Key": key}, timeout=120.0) as client,
        sync_playwright() as playwright,
    ):
        browser = playwright.chromium.launch(
            executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS
        )
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.set_default_timeout(300_000)
        start = time.perf_counter()
        page.goto(f"{base_url}/dashboard/")
        page.fill("#key", key)
        page.click("#sign-in-button")
        page.wait_for_selector('#view[data-view="overview"][data-ready="true"]')
        sign_in_ms = 1000 * (time.perf_counter() - start)
        name = "page load and sign-in"
        print(f"{name:<26} {_time_api(client, calls[name]):9.1f} {'':>9} {sign_in_ms:9.1f}")
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        for view in ("overview", "points", "table1", "trend", "correlation", "map"):
            api_ms = _time_api(client, calls[view])
            page_ms, first_ms = _time_page(page, view)
            print(f"{view:<26} {api_ms:9.1f} {page_ms:9.1f} {first_ms:9.1f}", flush=True)
            page.screenshot(path=str(SCREENSHOTS / f"year_{view}.png"), full_page=True)
        browser.close()
        name = "change points"
        print(f"{name:<26} {_time_api(client, calls[name]):9.1f}", flush=True)
    print(
        "(page load and sign-in: from opening /dashboard to the first overview drawn, once; "
        "1st page: the first of the repeats)"
    )


if __name__ == "__main__":
    main()
