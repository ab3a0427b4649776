"""The store and REST API under load, on SQLite and PostgreSQL, beside bare baselines.

1. Ingest latency: one client posts 58-point products of the paper's cell one after
   another to a real server (uvicorn with 1 worker process, then with one per CPU, as
   ``hvi serve --workers N`` runs it); p50/p99 of the round trip.
2. Sustained rate: 8 concurrent clients; products per second, and the CPU the server's
   processes and the bench's clients spent per product (the machine's cores are shared
   by both). Baseline in the same run: the same rows as the API writes for a product (the
   product with its request body, its 58 points, its ``Idempotency-Key`` record and the
   58 upserts of the day's rollup rows), one product per transaction, inserted straight
   through the driver (sqlite3 / psycopg) by 8 threads; beside it the product (without
   its body) and its points only, the baseline of earlier runs.
3. Dashboards over one year of one cell: 100,000 products x 58 points (5.8 M point rows,
   one product in twenty with CMM results), each query timed (median of 3).

PostgreSQL runs when ``DATABASE_URL`` names a server or ``CI=true`` (127.0.0.1:5432/test);
each run uses its own schema, dropped at the end. Targets (issue 6): ingest p99 < 25 ms
on SQLite; API rate >= half the baseline's; each dashboard query < 300 ms.
"""

from __future__ import annotations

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

import numpy as np
from sqlalchemy import create_engine, text

from backend.engine.frames import as_nested_list, invert, transform_from_xyzabc, transform_points
from backend.services import dashboards
from backend.services.keys import create_key
from backend.services.rollups import DAILY_SHARDS, daily_shard, daily_upsert_sql, day_of
from backend.services.stations import import_station, points_of, spec_from_config
from backend.station.config import load_station
from db.migrate import upgrade
from db.session import make_engine, make_sessionmaker, transaction
from tests.utils.seed import put_all_in_force
from tests.utils.servers import free_port, wait_healthy

CLIENTS = 8
LATENCY_POSTS = 300
RATE_SECONDS = 10.0
#: Server worker processes the ingest is measured with: one, and one per CPU.
WORKERS = sorted({1, os.cpu_count() or 1})
YEAR_PRODUCTS = 100_000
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


def _seed(url: str) -> tuple[str, str]:
    """Migrate, import the paper cell, activate design-pose calibrations; a PLC key."""
    upgrade(url)
    config, _, poses = _cell_readings()
    engine = make_engine(url)
    with transaction(make_sessionmaker(engine)) as session:
        station = import_station(session, spec_from_config(config))
        put_all_in_force(
            session, station.id, lambda name: poses[name], who="bench", reason="design pose"
        )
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
    port = free_port()
    process = subprocess.Popen(
        [sys.executable, "-m", "uvicorn", "backend.api.main:create_app", "--factory",
         "--port", str(port), "--log-level", "warning", "--workers", str(workers)],
        env={**os.environ, "DATABASE_URL": url},
    )  # fmt: skip
    base = f"http://127.0.0.1:{port}"
    try:
        wait_healthy(f"{base}/api/v1")
        yield base, port, process.pid
    finally:
        process.terminate()
        process.wait(timeout=10)


def _payload(station: str) -> bytes:
    """One product's body, encoded once, as a PLC bridge sends what it has: the clients'
    CPU is not the API's."""
    _, readings, _ = _cell_readings()
    return json.dumps({"station": station, "cycle": 1, "readings": readings}).encode()


def _ingest(url: str, workers: int, seeded: tuple[str, str] | None = None) -> dict[str, float]:
    key, station = seeded or _seed(url)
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


def _fill_year(url: str, kind: str) -> tuple[str, str]:
    """100,000 products x 58 points over a year, 1 in 20 with CMM results."""
    _, station = _seed(url)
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
    cursor = connection.cursor()
    batch = 2000
    for first in range(0, YEAR_PRODUCTS, batch):
        n = min(batch, YEAR_PRODUCTS - first)
        moments = [start + (first + i) * step for i in range(n)]
        rows = [
            (st_id, f"Y{first + i:07d}", 1, stamp(m), stamp(m), True, "[]", "{}", "{}", "{}", "0")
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
        point_rows = []
        cmm_rows = []
        for i, product_id in enumerate(ids):
            m = stamp(moments[i])
            for k, p in enumerate(points):
                c, d = comp[i, k], dev[i, k]
                point_rows.append(
                    (product_id, p.id, m, cal_id, *c, *c, *c, *c, *d, bool(np.all(abs(d) < 1)))
                )
                if (first + i) % CMM_EVERY == 0:
                    cmm_rows.append((product_id, p.id, *(c - 0.1), m, *c, "bench", m))
        cursor.executemany(
            f"INSERT INTO point_measurements ({POINT_COLUMNS}) VALUES ({', '.join([ph] * 20)})",
            [tuple(float(v) if isinstance(v, np.floating) else v for v in r) for r in point_rows],
        )
        cursor.executemany(
            "INSERT INTO cmm_results (product_id, point_id, x, y, z, measured_at, hybrid_x, "
            f"hybrid_y, hybrid_z, source, imported_at) VALUES ({', '.join([ph] * 11)})",
            [tuple(float(v) if isinstance(v, np.floating) else v for v in r) for r in cmm_rows],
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
    connection.close()
    return station, points[10].name


def _dashboards(url: str, kind: str) -> dict[str, float]:
    station, point = _fill_year(url, kind)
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


def main() -> None:
    kinds = ["sqlite"] + (["postgresql"] if _postgres_server() else [])
    if len(kinds) == 1:
        print("PostgreSQL skipped: set DATABASE_URL or CI=true to include it")
    print(
        f"ingest: 58-point products of the paper cell, {CLIENTS} clients for the rate, "
        f"{os.cpu_count()} CPUs; CPU ms per product of the server's processes and of the "
        "bench's clients during the rate"
    )
    print(
        "bare: the same rows as the API's straight through the driver (product with the "
        "request as raw, 58 points, key record, 58 day-rollup upserts); bare p+p: the "
        "product (raw '{}') and its points only, the baseline of earlier runs"
    )
    print(
        f"{'store':<11} {'workers':>7} {'p50 ms':>8} {'p99 ms':>8} {'API /s':>8} "
        f"{'bare /s':>8} {'ratio':>6} {'bare p+p':>9} {'ratio':>6} {'srv CPU':>8} "
        f"{'cli CPU':>8}"
    )
    for kind in kinds:
        with _database(kind) as url:
            seeded = _seed(url)
            raw = _payload(seeded[1]).decode()
            # The baselines before and after the API's runs, averaged: the machine is
            # shared, and its load drifts over the minute the runs take.
            first = _baseline(url, kind, raw, full=True), _baseline(url, kind, raw, full=False)
            runs = {workers: _ingest(url, workers, seeded) for workers in WORKERS}
            last = _baseline(url, kind, raw, full=True), _baseline(url, kind, raw, full=False)
        bare, bare_pp = (first[0] + last[0]) / 2, (first[1] + last[1]) / 2
        print(
            f"{kind:<11} bare before / after the API's runs: {first[0]:.1f} / {last[0]:.1f} "
            f"/s; bare p+p {first[1]:.1f} / {last[1]:.1f} /s",
            flush=True,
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
    for kind in kinds:
        with _database(kind) as url:
            for name, ms in _dashboards(url, kind).items():
                print(f"{kind:<11} {name:<40} {ms:9.1f}", flush=True)


if __name__ == "__main__":
    main()
