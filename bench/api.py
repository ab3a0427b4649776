"""The store and REST API under load, on SQLite and PostgreSQL, beside bare baselines.

The store is made as a user makes it (issue 16): the paper cell imported and commissioned
as the wizard and ``scripts/curl_round.sh`` do it, on the simulated cell of seed 0 (the
API's and the demo line's): a ``flexible`` session of the ten sphere scans, solved and
put in force, then a ``stationary`` session of one target capture per stationary sensor
with both camera images (PNG, base64: about 1.5 MB a capture, 16 MB in all), solved from
the holes found in them and put in force; then a year of one cell's products
(:data:`YEAR_PRODUCTS`, 100,000 x 58 points: 5.8 M point rows, one product in twenty with
CMM results, and their day rollups; ``BENCH_YEAR_PRODUCTS`` sets another count). On it:

1. Ingest latency: one client posts 58-point products of the paper's cell one after
   another to ``hvi serve`` as a user starts it (``python -m backend serve``, its
   defaults but ``--workers``: 1, then one per CPU, its default); p50/p99 of the round
   trip.
2. Sustained rate: 8 concurrent clients; products per second, and the CPU the server's
   processes and the bench's clients spent per product (the machine's cores are shared
   by both). Baseline in the same run: the same rows as the API writes for a product (the
   product with its request body, its 58 points, its ``Idempotency-Key`` record and the
   58 upserts of the day's rollup rows), one product per transaction, inserted straight
   through the driver (sqlite3 / psycopg) by 8 threads; beside it the product (without
   its body) and its points only, the baseline of earlier runs.
3. Dashboards over the year, each query timed (median of 3).

PostgreSQL runs when ``DATABASE_URL`` names a server or ``CI=true`` (127.0.0.1:5432/test);
each run uses its own schema, dropped at the end; ``BENCH_STORES=sqlite`` (or
``postgresql``) runs one. Targets: ingest p50 < 10 ms at one client on this store (issue
16), p99 < 25 ms on SQLite; API rate >= half the baseline's (issue 6); each dashboard
query < 300 ms. The bench's file also runs from another checkout of the project (``cd
/that/tree && PYTHONPATH=$PWD python /this/tree/bench/api.py``): its store, migrations
and server are then that tree's, as ``docs/api.md`` compares main's layout with this one.
"""

from __future__ import annotations

import base64
import functools
import http.client
import json
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from urllib.parse import quote

import cv2
import numpy as np
from sqlalchemy import create_engine, inspect, text

from backend.engine.frames import as_nested_list, invert, transform_from_xyzabc, transform_points
from backend.services import calibrations, dashboards, sessions
from backend.services.cell import profile_json
from backend.services.keys import create_key
from backend.services.rollups import DAILY_SHARDS, daily_shard, daily_upsert_sql, day_of
from backend.services.stations import import_station, points_of, spec_from_config
from backend.sim.driver import SimDriver
from backend.station.captures import capture_sphere_scans, capture_stationary
from backend.station.config import FACE_TOWARD_CAMERA, load_station
from db.migrate import upgrade
from db.session import make_engine, make_sessionmaker, transaction
from tests.utils.servers import free_port, wait_healthy

CLIENTS = 8
LATENCY_POSTS = 300
RATE_SECONDS = 10.0
#: Server worker processes the ingest is measured with: one, and one per CPU.
WORKERS = sorted({1, os.cpu_count() or 1})
YEAR_PRODUCTS = int(os.environ.get("BENCH_YEAR_PRODUCTS", "100000"))
CMM_EVERY = 20


def _postgres_server() -> str | None:
    url = os.environ.get("DATABASE_URL", "")
    if url.startswith("postgresql"):
        return url.replace("postgresql://", "postgresql+psycopg://", 1)
    if os.environ.get("CI") == "true":
        return "postgresql+psycopg://postgres@127.0.0.1:5432/test"
    return None


@contextmanager
def _database(kind: str) -> Iterator[str]:
    if kind == "sqlite":
        with tempfile.TemporaryDirectory(prefix="hvi-bench-") as folder:
            yield f"sqlite:///{Path(folder) / 'hvi.db'}"
        return
    server = _postgres_server()
    assert server is not None
    schema = f"bench_{uuid.uuid4().hex[:10]}"
    admin = create_engine(server)
    with admin.begin() as connection:
        connection.execute(text(f'CREATE SCHEMA "{schema}"'))
    try:
        sep = "&" if "?" in server else "?"
        yield f"{server}{sep}options={quote(f'-csearch_path={schema}')}"
    finally:
        with admin.begin() as connection:
            connection.execute(text(f'DROP SCHEMA "{schema}" CASCADE'))
        admin.dispose()


def _cell_readings() -> tuple[Any, list[dict[str, Any]], dict[str, Any]]:
    """The paper cell, one product's readings at nominal, and each sensor's pose."""
    config = load_station()
    T_base_work = transform_from_xyzabc(config.panel.design_T_base_work_xyzabc)
    poses = {s.name: s.design_pose() for s in config.sensors}
    flexible = config.flexible_sensor.name
    out = []
    for point in config.points:
        p_base = transform_points(T_base_work, np.asarray(point.nominal_work_mm))
        if point.sensor == flexible:
            assert point.taught_pose_xyzabc is not None
            T_base_flange = transform_from_xyzabc(point.taught_pose_xyzabc)
            p = transform_points(invert(T_base_flange @ poses[flexible]), p_base)
            out.append(
                {
                    "point": point.name,
                    "p_sensor_mm": [float(v) for v in p],
                    "T_base_flange": as_nested_list(T_base_flange),
                }
            )
        else:
            p = transform_points(invert(poses[point.sensor]), p_base)
            out.append({"point": point.name, "p_sensor_mm": [float(v) for v in p]})
    return config, out, poses


@functools.cache
def _commissioning_inputs() -> tuple[list[dict[str, Any]], list[tuple[str, dict[str, Any]]]]:
    """What a technician gives the wizard on the simulated cell of seed 0 (the API's and
    the demo line's): the flexible sensor's ten sphere scans, and per stationary sensor one
    target capture with both camera images (PNG, base64), as the cell's target drafts
    record them (``backend/services/cell.py``) and ``scripts/curl_round.sh`` posts them.
    Captured once per run (about 4 s a sensor), for every store."""
    config = load_station()
    driver = SimDriver(config, 0)
    scans = []
    for scan in capture_sphere_scans(driver):
        body: dict[str, Any] = {
            "T_base_flange": as_nested_list(scan.T_base_flange),
            "motion": scan.motion,
            "profile_mm": profile_json(scan.profile_mm),
        }
        if scan.joints_deg is not None:
            body["joints_deg"] = [float(v) for v in scan.joints_deg]
        scans.append(body)
    captures = []
    for sensor in config.stationary_sensors:
        capture = capture_stationary(driver, sensor.name)
        views = {}
        for view, image in (("flex", capture.flex_image), ("stationary", capture.stationary_image)):
            ok, png = cv2.imencode(".png", image)
            assert ok
            views[view] = {
                "image_base64": base64.b64encode(png.tobytes()).decode("ascii"),
                "face_toward_camera": FACE_TOWARD_CAMERA,
            }
        body = {
            "T_base_flange": as_nested_list(capture.T_base_flange),
            "joints_deg": [float(v) for v in driver.read_joints()],
            **views,
        }
        captures.append((sensor.name, body))
    return scans, captures


def _seed(url: str) -> tuple[str, str]:
    """Migrate, import the paper cell and commission it as a technician does (the wizard,
    ``scripts/curl_round.sh``): a flexible session of the sphere scans, solved and put in
    force, then a stationary session of one target capture with both images per sensor,
    solved (Eq. 23 from the holes found in the images) and each put in force; a PLC key."""
    upgrade(url)
    config = load_station()
    scans, captures = _commissioning_inputs()
    engine = make_engine(url)
    with transaction(make_sessionmaker(engine)) as session:
        import_station(session, spec_from_config(config))
        run = sessions.create_session(session, config.name, "flexible", {}, "bench")
        for scan in scans:
            sessions.add_input(session, run.id, "sphere_scan", scan, None)
        for made in sessions.solve_session(session, run.id, "bench"):
            calibrations.activate(session, made.id, "bench", "commissioning")
        run = sessions.create_session(session, config.name, "stationary", {}, "bench")
        for name, capture in captures:
            sessions.add_input(session, run.id, "target_capture", capture, name)
        for made in sessions.solve_session(session, run.id, "bench"):
            calibrations.activate(session, made.id, "bench", "commissioning")
        key = create_key(session, "plc")[1]
    engine.dispose()
    return key, config.name


def _tree_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` and its live descendants (Linux)."""
    total = 0.0
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        for task in Path(f"/proc/{pid}/task").iterdir():
            for child in (task / "children").read_text().split():
                total += _tree_cpu_s(int(child))
    except (FileNotFoundError, ProcessLookupError, IndexError):
        pass
    return total


@contextmanager
def _server(url: str, workers: int) -> Iterator[tuple[str, int, int]]:
    """``hvi serve`` as a user starts it (its defaults: log level info, with more than one
    worker the process holding the cell), on a free port with ``workers`` processes."""
    port = free_port()
    with tempfile.TemporaryFile() as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "backend", "serve", "--port", str(port),
             "--workers", str(workers)],
            env={**os.environ, "DATABASE_URL": url}, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        base = f"http://127.0.0.1:{port}"
        try:
            try:
                wait_healthy(f"{base}/api/v1", timeout_s=300.0)
            except RuntimeError:
                log.seek(0)
                print(log.read()[-4000:].decode(errors="replace"), file=sys.stderr)
                raise
            yield base, port, process.pid
        finally:
            process.terminate()
            process.wait(timeout=30)


def _payload(station: str) -> bytes:
    """One product's body, encoded once, as a PLC bridge sends what it has: the clients'
    CPU is not the API's."""
    _, readings, _ = _cell_readings()
    return json.dumps({"station": station, "cycle": 1, "readings": readings}).encode()


def _ingest(url: str, workers: int, seeded: tuple[str, str]) -> dict[str, float]:
    key, station = seeded
    counter = iter(range(10**9))
    lock = threading.Lock()

    payload = _payload(station)

    def post(client: http.client.HTTPConnection) -> float:
        with lock:
            n = next(counter)
        start = time.perf_counter()
        client.request(
            "POST",
            f"/api/v1/products/B{workers}-{n:07d}/measurements",
            body=payload,
            headers={
                "X-API-Key": key,
                "Idempotency-Key": f"B{workers}-{n:07d}",
                "Content-Type": "application/json",
            },
        )
        response = client.getresponse()
        answer = response.read()
        elapsed = time.perf_counter() - start
        if response.status != 201 or response.getheader("Idempotent-Replayed"):
            raise RuntimeError(f"ingest failed: {response.status} {answer[:200]!r}")
        return elapsed

    with _server(url, workers) as (_, port, pid):
        # http.client on one kept-alive connection per client: the bench's clients share
        # the machine's cores with the server, so they cost it as little as a client can.
        client = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        for _ in range(20):  # warm up
            post(client)
        latencies = sorted(post(client) for _ in range(LATENCY_POSTS))
        client.close()
        done = [0] * CLIENTS
        stop = time.perf_counter() + RATE_SECONDS

        def worker(k: int) -> None:
            connection = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
            while time.perf_counter() < stop:
                post(connection)
                done[k] += 1
            connection.close()

        server_cpu, client_cpu = _tree_cpu_s(pid), time.process_time()
        rate = _clients_rate(worker, done)
        server_cpu, client_cpu = _tree_cpu_s(pid) - server_cpu, time.process_time() - client_cpu
    _settle(url)
    return {
        "p50_ms": 1000 * latencies[len(latencies) // 2],
        "p99_ms": 1000 * latencies[int(len(latencies) * 0.99) - 1],
        "rate": rate,
        "server_cpu_ms": 1000 * server_cpu / max(sum(done), 1),
        "client_cpu_ms": 1000 * client_cpu / max(sum(done), 1),
    }


def _driver_rows(
    point_ids: list[int], cal_id: int, raw: str
) -> tuple[tuple[Any, ...], list[tuple[Any, ...]], list[tuple[Any, ...]]]:
    """A product row, its 58 point rows and its 58 ``point_daily`` rows (but their shard,
    the product's): the columns the API writes, with the request body as the product's
    ``raw``, as the API stores it."""
    now = datetime.now(UTC)
    product = (now, now, True, "[]", "{}", "{}", raw, "0" * 64)
    values = (1.0,) * 15
    points = [(pid, now, cal_id, *values, True) for pid in point_ids]
    daily = [(pid, day_of(now), 1, 0, *(0.1,) * 12) for pid in sorted(point_ids)]  # no shard
    return product, points, daily


PRODUCT_COLUMNS = (
    'station_id, serial, cycle, measured_at, received_at, ok, "T_work_base", rps_residuals, '
    "calibration_ids, raw, request_hash"
)
POINT_COLUMNS = (
    "product_id, point_id, measured_at, calibration_id, raw_x, raw_y, raw_z, base_x, base_y, "
    "base_z, work_x, work_y, work_z, comp_x, comp_y, comp_z, dev_x, dev_y, dev_z, ok"
)
KEY_COLUMNS = "key, request_hash, product_id, created_at"


def _baseline(url: str, kind: str, raw: str, full: bool) -> float:
    """Products per second inserted straight through the driver by 8 threads.

    ``full``: the rows the API writes for a product, in one transaction: the product (its
    ``raw`` the request body), its 58 points, its ``Idempotency-Key`` record, and the 58
    upserts of the day's ``point_daily`` rows (the statement ingest binds). Otherwise the
    product (``raw`` = ``{}``) and its points only, as earlier sessions' baseline was.
    """
    engine = make_engine(url)
    with engine.connect() as connection:
        station_id = connection.execute(text("SELECT id FROM stations")).scalar_one()
        point_ids = [r[0] for r in connection.execute(text("SELECT id FROM feature_points"))]
        cal_id = connection.execute(text("SELECT min(id) FROM calibrations")).scalar_one()
    engine.dispose()
    counter = iter(range(10**9))
    lock = threading.Lock()
    done = [0] * CLIENTS
    stop = time.perf_counter() + RATE_SECONDS
    ph = "?" if kind == "sqlite" else "%s"
    daily_sql = daily_upsert_sql() if kind == "sqlite" else daily_upsert_sql().replace("?", ph)
    tag = f"{'F' if full else 'D'}{uuid.uuid4().hex[:6]}-"  # serials unique per run

    def connect() -> Any:
        if kind == "sqlite":
            import sqlite3

            c = sqlite3.connect(url.removeprefix("sqlite:///"), timeout=30)
            c.execute("PRAGMA journal_mode=WAL")
            c.execute("PRAGMA synchronous=NORMAL")
            return c
        import psycopg

        plain = url.replace("postgresql+psycopg://", "postgresql://", 1)
        return psycopg.connect(plain)

    def worker(k: int) -> None:
        connection = connect()
        product, points, daily = _driver_rows(point_ids, cal_id, raw if full else "{}")
        while time.perf_counter() < stop:
            with lock:
                n = next(counter)
            cursor = connection.cursor()
            cursor.execute(
                f"INSERT INTO products ({PRODUCT_COLUMNS}) VALUES ({', '.join([ph] * 11)})"
                + (" RETURNING id" if kind != "sqlite" else ""),
                (station_id, f"{tag}{n:07d}", 1, *product),
            )
            product_id = cursor.lastrowid if kind == "sqlite" else cursor.fetchone()[0]
            cursor.executemany(
                f"INSERT INTO point_measurements ({POINT_COLUMNS}) VALUES ({', '.join([ph] * 20)})",
                [(product_id, *row) for row in points],
            )
            if full:
                cursor.execute(
                    f"INSERT INTO idempotency_records ({KEY_COLUMNS}) "
                    f"VALUES ({', '.join([ph] * 4)})",
                    (f"{tag}{n:07d}", "0" * 64, product_id, product[1]),
                )
                shard = daily_shard(kind, product_id)  # as ingest: the product's own shard
                cursor.executemany(daily_sql, [(p, d, shard, *rest) for p, d, *rest in daily])
            connection.commit()
            done[k] += 1
        connection.close()

    rate = _clients_rate(worker, done)
    _settle(url)
    return rate


def _clients_rate(worker: Callable[[int], None], done: list[int]) -> float:
    """``worker(k)`` run by each of the ``CLIENTS`` threads at once, ``done[k]`` counting
    what it did; the products per second of them all, from their start to the last's end."""
    threads = [threading.Thread(target=worker, args=(k,)) for k in range(CLIENTS)]
    start = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return sum(done) / (time.perf_counter() - start)


def _settle(url: str) -> None:
    """After a run, outside its timing: SQLite's WAL copied into the database and emptied,
    so that the next run (the API's server checkpoints in a background thread, on its own
    CPU) does not pay for this one's writes."""
    if url.startswith("sqlite"):
        import sqlite3

        with sqlite3.connect(url.removeprefix("sqlite:///"), timeout=30) as connection:
            connection.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchall()


def _fill_year(url: str, kind: str) -> str:
    """A seeded store's year of products (:data:`YEAR_PRODUCTS` x 58 points over 2026, 1
    in 20 with CMM results) and its day rollups; answers a point's name."""
    engine = make_engine(url)
    with make_sessionmaker(engine)() as session:
        st_id = session.execute(text("SELECT id FROM stations")).scalar_one()
        points = points_of(session, st_id)
        cal_id = session.execute(text("SELECT min(id) FROM calibrations")).scalar_one()
    engine.dispose()
    rng = np.random.default_rng(0)
    nominal = np.array([[p.nominal_x, p.nominal_y, p.nominal_z] for p in points])
    start = datetime(2026, 1, 1, tzinfo=UTC)
    step = timedelta(days=365) / YEAR_PRODUCTS
    ph = "?" if kind == "sqlite" else "%s"
    if kind == "sqlite":
        import sqlite3

        connection: Any = sqlite3.connect(url.removeprefix("sqlite:///"))
        stamp: Callable[[datetime], Any] = lambda m: m.strftime("%Y-%m-%d %H:%M:%S.%f")  # noqa: E731
    else:
        import psycopg

        connection = psycopg.connect(url.replace("postgresql+psycopg://", "postgresql://", 1))
        stamp = lambda m: m  # noqa: E731
    try:  # closed on any error too: the store's schema is dropped after it
        cursor = connection.cursor()
        batch = 2000
        for first in range(0, YEAR_PRODUCTS, batch):
            n = min(batch, YEAR_PRODUCTS - first)
            moments = [start + (first + i) * step for i in range(n)]
            rows = [
                (
                    st_id,
                    f"Y{first + i:07d}",
                    1,
                    stamp(m),
                    stamp(m),
                    True,
                    "[]",
                    "{}",
                    "{}",
                    "{}",
                    "0",
                )
                for i, m in enumerate(moments)
            ]
            cursor.executemany(
                f"INSERT INTO products ({PRODUCT_COLUMNS}) VALUES ({', '.join([ph] * 11)})", rows
            )
            cursor.execute(
                f"SELECT id FROM products WHERE serial >= {ph} AND serial <= {ph} ORDER BY serial",
                (f"Y{first:07d}", f"Y{first + n - 1:07d}"),
            )
            ids = [r[0] for r in cursor.fetchall()]
            dev = rng.normal(0.0, 0.2, (n, len(points), 3))
            comp = nominal + dev
            # Plain Python numbers, column by column (numpy's ``tolist``): the same values
            # as element by element, in a fraction of the time.
            comp_l, dev_l, cmm_l = comp.tolist(), dev.tolist(), (comp - 0.1).tolist()
            ok_l = np.all(np.abs(dev) < 1, axis=2).tolist()
            point_ids = [p.id for p in points]
            point_rows: list[tuple[Any, ...]] = []
            cmm_rows: list[tuple[Any, ...]] = []
            for i, product_id in enumerate(ids):
                m = stamp(moments[i])
                point_rows.extend(
                    (product_id, pid, m, cal_id, *c, *c, *c, *c, *d, ok)
                    for pid, c, d, ok in zip(point_ids, comp_l[i], dev_l[i], ok_l[i], strict=True)
                )
                if (first + i) % CMM_EVERY == 0:
                    cmm_rows.extend(
                        (product_id, pid, *x, m, *c, "bench", m)
                        for pid, x, c in zip(point_ids, cmm_l[i], comp_l[i], strict=True)
                    )
            cursor.executemany(
                f"INSERT INTO point_measurements ({POINT_COLUMNS}) VALUES ({', '.join([ph] * 20)})",
                point_rows,
            )
            cursor.executemany(
                "INSERT INTO cmm_results (product_id, point_id, x, y, z, measured_at, hybrid_x, "
                f"hybrid_y, hybrid_z, source, imported_at) VALUES ({', '.join([ph] * 11)})",
                cmm_rows,
            )
            connection.commit()
        # The rollups ingest keeps, built here in one statement as migration 0002 does.
        day = (
            "strftime('%Y-%m-%d', measured_at)"
            if kind == "sqlite"
            else "to_char(timezone('UTC', measured_at), 'YYYY-MM-DD')"
        )
        sums = ", ".join(f"sum(dev_{a}), sum(dev_{a} * dev_{a})" for a in "xyz")
        extremes = ", ".join(f"min(dev_{a}), max(dev_{a})" for a in "xyz")
        columns = ", ".join(f"s_{a}, ss_{a}" for a in "xyz") + ", "
        columns += ", ".join(f"min_{a}, max_{a}" for a in "xyz")
        # In the shards ingest adds to (PostgreSQL: the product's id mod 8).
        shard = f"product_id % {DAILY_SHARDS.get(kind, 1)}"
        cursor.execute(
            f"INSERT INTO point_daily (point_id, day, shard, n, nok, {columns}) "
            f"SELECT point_id, {day}, {shard}, count(*), sum(CASE WHEN ok THEN 0 ELSE 1 END), "
            f"{sums}, {extremes} FROM point_measurements GROUP BY point_id, {day}, {shard}"
        )
        h = {a: f"(c.hybrid_{a} - f.nominal_{a})" for a in "xyz"}
        m = {a: f"(c.{a} - f.nominal_{a})" for a in "xyz"}
        terms = [f"sum({h[a]})" for a in "xyz"] + [f"sum({m[a]})" for a in "xyz"]
        terms += [f"sum({h[a]} * {h[a]})" for a in "xyz"] + [f"sum({m[a]} * {m[a]})" for a in "xyz"]
        terms += [f"sum({h[a]} * {m[a]})" for a in "xyz"]
        names = ", ".join(f"{k}_{a}" for k in ("sh", "sc", "shh", "scc", "shc") for a in "xyz")
        cday = day.replace("measured_at", "c.measured_at")
        cursor.execute(
            f"INSERT INTO cmm_daily (point_id, day, n, {names}) SELECT c.point_id, {cday}, "
            f"count(*), {', '.join(terms)} FROM cmm_results c JOIN feature_points f "
            f"ON f.id = c.point_id GROUP BY c.point_id, {cday}"
        )
        cursor.execute("ANALYZE")
        connection.commit()
    finally:
        connection.close()
    return points[10].name


def _dashboards(url: str, station: str, point: str) -> dict[str, float]:
    engine = make_engine(url)
    factory = make_sessionmaker(engine)
    year = (datetime(2026, 1, 1, tzinfo=UTC), datetime(2027, 1, 1, tzinfo=UTC))
    queries: dict[str, Callable[[Any], Any]] = {
        "points (stats, Cp/Cpk)": lambda s: dashboards.point_statistics(s, station, *year),
        "correlation (r, Lilliefors, Table 1)": lambda s: dashboards.correlation(s, station, *year),
        "trend (one point, per day)": lambda s: dashboards.trend(s, station, point, *year, "day"),
    }
    out = {}
    for name, query in queries.items():
        times = []
        for _ in range(3):
            with factory() as session:
                start = time.perf_counter()
                query(session)
                times.append(time.perf_counter() - start)
        out[name] = 1000 * statistics.median(times)
    engine.dispose()
    return out


def _store_summary(url: str) -> str:
    """What the store holds before the runs: products, calibrations and the size of their
    inputs (in ``calibration_inputs`` from migration 0007, else in ``calibrations``)."""
    engine = make_engine(url)
    try:
        with engine.connect() as c:
            products = c.execute(text("SELECT count(*) FROM products")).scalar_one()
            count = c.execute(text("SELECT count(*) FROM calibrations")).scalar_one()
            table = "calibration_inputs" if inspect(c).has_table("calibration_inputs") else None
            size = (
                "octet_length(CAST(inputs AS text))"
                if c.dialect.name != "sqlite"
                else ("length(inputs)")
            )
            inputs = c.execute(
                text(f"SELECT sum({size}) FROM {table or 'calibrations'}")
            ).scalar_one()
    finally:
        engine.dispose()
    where = "their own table" if table else "the calibrations' rows"
    return (
        f"{products:,} products, {count} calibrations with {inputs / 1e6:.1f} MB of inputs "
        f"in {where}"
    )


def _load() -> str:
    return "load average " + " ".join(f"{v:.1f}" for v in os.getloadavg())


def main() -> None:
    kinds = ["sqlite"] + (["postgresql"] if _postgres_server() else [])
    only = os.environ.get("BENCH_STORES")
    if only:
        kinds = [k for k in kinds if k in only.split(",")]
    if "postgresql" not in kinds:
        print("PostgreSQL skipped: set DATABASE_URL or CI=true to include it")
    print(
        "store: the paper cell commissioned as a technician does (sphere scans; one target "
        f"capture with both images per stationary sensor), then a year of {YEAR_PRODUCTS:,} "
        "products"
    )
    print(
        f"ingest: 58-point products of the paper cell to `hvi serve`, {CLIENTS} clients for "
        f"the rate, {os.cpu_count()} CPUs; CPU ms per product of the server's processes and "
        "of the bench's clients during the rate"
    )
    print(
        "bare: the same rows as the API's straight through the driver (product with the "
        "request as raw, 58 points, key record, 58 day-rollup upserts); bare p+p: the "
        "product (raw '{}') and its points only, the baseline of earlier runs"
    )
    dashboards_of: dict[str, dict[str, float]] = {}
    for kind in kinds:
        with _database(kind) as url:
            started = time.perf_counter()
            seeded = _seed(url)
            point = _fill_year(url, kind)
            print(
                f"{kind:<11} store: {_store_summary(url)} (made in "
                f"{time.perf_counter() - started:.0f} s); {_load()}",
                flush=True,
            )
            dashboards_of[kind] = _dashboards(url, seeded[1], point)
            raw = _payload(seeded[1]).decode()
            # The baselines before and after the API's runs, averaged: the machine is
            # shared, and its load drifts over the minute the runs take.
            first = _baseline(url, kind, raw, full=True), _baseline(url, kind, raw, full=False)
            runs = {workers: _ingest(url, workers, seeded) for workers in WORKERS}
            last = _baseline(url, kind, raw, full=True), _baseline(url, kind, raw, full=False)
        bare, bare_pp = (first[0] + last[0]) / 2, (first[1] + last[1]) / 2
        print(
            f"{kind:<11} bare before / after the API's runs: {first[0]:.1f} / {last[0]:.1f} "
            f"/s; bare p+p {first[1]:.1f} / {last[1]:.1f} /s; {_load()}",
            flush=True,
        )
        print(
            f"{'store':<11} {'workers':>7} {'p50 ms':>8} {'p99 ms':>8} {'API /s':>8} "
            f"{'bare /s':>8} {'ratio':>6} {'bare p+p':>9} {'ratio':>6} {'srv CPU':>8} "
            f"{'cli CPU':>8}"
        )
        for workers, ingest in runs.items():
            print(
                f"{kind:<11} {workers:7d} {ingest['p50_ms']:8.1f} {ingest['p99_ms']:8.1f} "
                f"{ingest['rate']:8.1f} {bare:8.1f} {ingest['rate'] / bare:6.2f} "
                f"{bare_pp:9.1f} {ingest['rate'] / bare_pp:6.2f} "
                f"{ingest['server_cpu_ms']:8.1f} {ingest['client_cpu_ms']:8.1f}",
                flush=True,
            )
    print(f"\ndashboards over {YEAR_PRODUCTS:,} products x 58 points (median of 3, ms)")
    for kind, times in dashboards_of.items():
        for name, ms in times.items():
            print(f"{kind:<11} {name:<40} {ms:9.1f}", flush=True)


if __name__ == "__main__":
    main()
