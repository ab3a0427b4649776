"""Inspection of one product: the PLC's raw readings to judged work-frame points.

For each feature point the reading ``p_sensor`` (sensor frame, mm) is unified in the robot
base frame with the sensor's active calibration (paper Eq. 1-2: ``T_base_flange
T_flange_sensor p`` for the flexible sensor, ``T_base_sensor p`` for a stationary one);
the three locating points give the workpiece frame by the 3-2-1 rule (section 2.2,
Eq. 3-5); every point is mapped into it, compensated with the active offset set (Eq. 25)
and judged against its tolerance, axis by axis. The product and its points are written
once, with the ids of the calibrations and offset set used.

Idempotency: an ``Idempotency-Key`` and the unique (station, serial, cycle) both make a
retry answer the stored product; the same key or cycle with another body is refused.

Speed (``bench/api.py``): what never changes is read once per engine and kept in
:class:`_Cache` -- a station's sensors and points (never edited once imported), each
calibration's pose (immutable once made) and each offset set's values (immutable). Which
calibrations and offset set are *in force* is read on every request, in the request's own
transaction (one query, :data:`_VERSION_SQL`), so an activation committed by any process
is used by the next product. Every cached entry is keyed by its row id *and* creation
time, so a row id reused after a rollback never answers with another row's data. The
writes go straight to the driver (one product row, one ``executemany`` of the point rows,
one of the day-rollup upserts, issued last so that concurrent products hold the rollup
rows' locks only for their commit; on PostgreSQL a product adds to its own shard of the
day's rows, ``rollups.daily_shard``).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import threading
import time
import weakref
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any

import msgspec
import numpy as np
from sqlalchemy import Engine, select
from sqlalchemy.engine import Connection, Dialect
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from sqlalchemy.orm import Session

from backend.engine.compensation import compensate
from backend.engine.errors import InputError
from backend.engine.frames import (
    ORTHONORMALITY_TOLERANCE,
    FloatArray,
    as_nested_list,
    parse_pose,
)
from backend.engine.workpiece import solve_321
from backend.services.errors import ConflictError, InvalidError
from backend.services.rollups import (
    daily_shard,
    daily_upsert_sql,
    daily_upsert_unnest_sql,
    day_of,
)
from backend.services.stations import get_station
from db import session as store
from db.models import (
    Calibration,
    FeaturePoint,
    OffsetValue,
    PointMeasurement,
    Product,
    Sensor,
    Station,
)

AXES = ("x", "y", "z")

#: The 3-2-1 solve used by ingest. ``"so3"`` (Newton on SO(3) x R^3) finds the same root
#: of the six Eq. 3 conditions as the paper's Eq. 5 penalty (``"penalty"``; agreement to
#: 1e-9 mm is tested) in a third of the time.
WORKPIECE_METHOD = "so3"


@dataclass(frozen=True)
class Reading:
    """One point's raw reading: ``p_sensor_mm`` in its sensor's frame.

    ``T_base_flange`` (a 4x4 list or ``{"xyzabc": [...]}``) is the flange pose the robot
    reported when the flexible sensor took the reading; stationary readings have none.
    ``sensor``, when given, must be the sensor the station assigns to the point.
    ``joints_deg`` (6,), optional on flexible readings, are the robot's joints at the
    reading: a robot calibration in force then gives the flange pose from them (else from
    the nominal inverse kinematics of ``T_base_flange``).
    """

    point: str
    p_sensor_mm: tuple[float, float, float]
    T_base_flange: Any = None
    sensor: str | None = None
    joints_deg: tuple[float, ...] | None = None


_SORTED = msgspec.json.Encoder(order="sorted")
_NUMBERS = msgspec.json.Encoder()


def _canonical(serial: str, body: Mapping[str, Any]) -> tuple[bytes, bytes]:
    """The canonical JSON (keys sorted) of ``{"serial", "body"}``, and the body's alone."""
    body_json = _SORTED.encode(body)
    # Sorted keys: "body" < "serial".
    return b'{"body":' + body_json + b',"serial":' + _SORTED.encode(serial) + b"}", body_json


def request_hash(serial: str, body: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON (keys sorted, by msgspec) of the serial and the body."""
    return hashlib.sha256(_canonical(serial, body)[0]).hexdigest()


def legacy_request_hash(serial: str, body: Mapping[str, Any]) -> str:
    """The hash products stored before msgspec carry: ``json.dumps(sort_keys=True)``'s
    canonical form (it spells some floats and non-ASCII text differently)."""
    canonical = json.dumps({"serial": serial, "body": body}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


def _same_request(stored: str, digest: str, serial: str, body: Mapping[str, Any]) -> bool:
    return stored == digest or stored == legacy_request_hash(serial, body)


def _as_utc(moment: datetime) -> datetime:
    return moment.replace(tzinfo=UTC) if moment.tzinfo is None else moment.astimezone(UTC)


def product_answer(session: Session, product: Product, station: Station) -> dict[str, Any]:
    """The answer the PLC gets for a product: OK/NOK per point and overall."""
    rows = session.execute(
        select(PointMeasurement, FeaturePoint)
        .join(FeaturePoint, FeaturePoint.id == PointMeasurement.point_id)
        .where(PointMeasurement.product_id == product.id)
        .order_by(FeaturePoint.ordinal)
    ).all()
    return {
        "product_id": product.id,
        "station": station.name,
        "serial": product.serial,
        "cycle": product.cycle,
        "measured_at": _as_utc(product.measured_at).isoformat(),
        "ok": product.ok,
        "calibration_ids": product.calibration_ids,
        "offset_set_id": product.offset_set_id,
        "T_work_base": product.T_work_base,
        "points": [
            {
                "point": fp.name,
                "ok": pm.ok,
                "work_mm": [pm.work_x, pm.work_y, pm.work_z],
                "compensated_mm": [pm.comp_x, pm.comp_y, pm.comp_z],
                "deviation_mm": [pm.dev_x, pm.dev_y, pm.dev_z],
                "tolerance_mm": [fp.tol_x, fp.tol_y, fp.tol_z],
            }
            for pm, fp in rows
        ],
    }


@dataclass(frozen=True)
class IngestAnswer:
    """What the route answers: the product's judgement, and whether it was a replay."""

    body: dict[str, Any]
    replayed: bool


def _replay(session: Session, product_id: int, station: Station | None = None) -> IngestAnswer:
    product = session.get(Product, product_id)
    assert product is not None  # the foreign key guarantees it
    station = station or session.get(Station, product.station_id)
    assert station is not None
    return IngestAnswer(product_answer(session, product, station), replayed=True)


# --- what is read once per engine -------------------------------------------------------


@dataclass(frozen=True)
class _StationData:
    """A station's sensors and points, in point order (``FeaturePoint.ordinal``)."""

    id: int
    name: str
    sensor_names: dict[int, str]
    sensor_kinds: dict[int, str]
    point_ids: list[int]
    point_names: list[str]
    index_of: dict[str, int]
    sensor_of: list[int]  # sensor id per point
    flexible: FloatArray  # (n,) bool
    nominal: FloatArray  # (n, 3) work frame, mm
    tol: FloatArray  # (n, 3) +/- mm
    tol_lists: list[list[float]]
    datum: dict[str, int]  # RPS role -> point index


@dataclass(frozen=True)
class _Pose:
    """A calibration in force: its pose, kind and (kind ``"robot"``) robot calibration."""

    id: int
    T: FloatArray
    kind: str
    robot: Any = None


@dataclass
class _Cache:
    """Immutable rows of one engine's store, keyed by ``(id, created_at)``; and the
    process's SQLite writer lock (:func:`writing`)."""

    stations: dict[tuple[int, Any], _StationData] = field(default_factory=dict)
    poses: dict[tuple[int, Any], _Pose] = field(default_factory=dict)
    offsets: dict[tuple[int, Any, int], FloatArray] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)
    writer: threading.Lock = field(default_factory=threading.Lock)
    #: The open lock file beside an SQLite database (:class:`_WriterHold`), or ``None``.
    writer_file: int | None = None


_WRITING = "hvi.ingest.writing"
#: How often a writer of one process polls the lock file another process holds: every
#: 0.1 ms for the first 5 ms (a turn is about 2 ms, and each poll's delay is the file's
#: idle time: at 8 clients on 2 workers 0.1 ms gave 320 products/s, 0.5 ms 269, 2 ms 236),
#: then every 1 ms. SQLite's own busy handler sleeps 1, 2, 5, 10 ... ms.
_FILE_LOCK_POLL_S = 0.0001
_FILE_LOCK_FAST_S = 0.005
_FILE_LOCK_SLOW_POLL_S = 0.001


class _WriterHold:
    """The writer's turn: the process's lock, then (SQLite file) an exclusive ``flock`` of
    ``<database>-writer.lock``, so that the workers of ``hvi serve --workers N`` queue
    for the file as the threads of one process queue for the lock. The kernel lets the
    ``flock`` go when its process dies, so a killed worker never leaves it held."""

    def __init__(self, cache: _Cache, path: str | None) -> None:
        self.cache = cache
        self.path = path
        self.file_held = False

    def acquire(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        if not self.cache.writer.acquire(timeout=timeout_s):
            return False
        if self.path is None:
            return True
        with self.cache.lock:
            if self.cache.writer_file is None:
                fd = os.open(
                    f"{self.path}-writer.lock", os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644
                )
                self.cache.writer_file = fd
                weakref.finalize(self.cache, os.close, fd)
        fast_until = time.monotonic() + _FILE_LOCK_FAST_S
        while True:
            try:
                fcntl.flock(self.cache.writer_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
                self.file_held = True
                return True
            except BlockingIOError:
                now = time.monotonic()
                if now > deadline:
                    self.cache.writer.release()
                    return False
                time.sleep(_FILE_LOCK_POLL_S if now < fast_until else _FILE_LOCK_SLOW_POLL_S)

    def release(self) -> None:
        if self.file_held and self.cache.writer_file is not None:
            fcntl.flock(self.cache.writer_file, fcntl.LOCK_UN)
            self.file_held = False
        self.cache.writer.release()


@contextmanager
def writing(session: Session) -> Iterator[None]:
    """Around an ingest and its commit: on SQLite, the request's writes (from the product
    row to the commit) queue on one lock per process and engine.

    SQLite lets one writer in at a time; the others retry on a back-off of 1, 2, 5, 10 ...
    ms (its busy handler), so concurrent requests sleep while the file is already free.
    Queued on a lock they follow each other at once; the reads and the computing before
    the writes stay concurrent. The ingests of other processes on the same file queue on
    its lock file (:class:`_WriterHold`); other writers (imports, calibrations) still meet
    at the busy handler. Elsewhere, and for callers outside this block, nothing changes.
    """
    session.info[_WRITING] = None
    try:
        yield
    except BaseException:
        if session.info.get(_WRITING) is not None:
            session.rollback()  # let the file go before the next writer is let in
        raise
    finally:
        held = session.info.pop(_WRITING, None)
        if held is not None:
            held.release()


def _hold_writer(session: Session, cache: _Cache) -> None:
    waiting = _WRITING in session.info and session.info[_WRITING] is None
    engine = session.connection().engine
    if waiting and engine.dialect.name == "sqlite":
        database = engine.url.database
        file = database if database and database != ":memory:" else None
        hold = _WriterHold(cache, os.path.abspath(file) if file else None)
        # Waiting no longer than SQLite itself would: then the store is busy (503).
        if not hold.acquire(store.SQLITE_BUSY_TIMEOUT_MS / 1000):
            raise PoolTimeoutError("the store is busy with other writers")
        session.info[_WRITING] = hold


_CACHES: weakref.WeakKeyDictionary[Engine, _Cache] = weakref.WeakKeyDictionary()
_CACHES_LOCK = threading.Lock()
#: Bound on each cache (entries are small; a store has a few stations and some hundred
#: calibrations over its life). Over it the cache is cleared and refilled on demand.
_CACHE_MAX = 4096


def _cache_of(engine: Engine) -> _Cache:
    with _CACHES_LOCK:
        cache = _CACHES.get(engine)
        if cache is None:
            cache = _CACHES[engine] = _Cache()
        return cache


def _remember(table: dict[Any, Any], key: Any, value: Any, lock: threading.Lock) -> None:
    with lock:
        if len(table) >= _CACHE_MAX:
            table.clear()
        table[key] = value


def _load_station(session: Session, station_id: int, name: str) -> _StationData:
    sensors = session.execute(
        select(Sensor.id, Sensor.name, Sensor.kind).where(Sensor.station_id == station_id)
    ).all()
    points = session.execute(
        select(
            FeaturePoint.id,
            FeaturePoint.name,
            FeaturePoint.sensor_id,
            FeaturePoint.nominal_x,
            FeaturePoint.nominal_y,
            FeaturePoint.nominal_z,
            FeaturePoint.tol_x,
            FeaturePoint.tol_y,
            FeaturePoint.tol_z,
            FeaturePoint.rps_role,
        )
        .where(FeaturePoint.station_id == station_id)
        .order_by(FeaturePoint.ordinal)
    ).all()
    kinds = {s.id: s.kind for s in sensors}
    tol = np.array([[p.tol_x, p.tol_y, p.tol_z] for p in points], dtype=float).reshape(-1, 3)
    return _StationData(
        id=station_id,
        name=name,
        sensor_names={s.id: s.name for s in sensors},
        sensor_kinds=kinds,
        point_ids=[p.id for p in points],
        point_names=[p.name for p in points],
        index_of={p.name: k for k, p in enumerate(points)},
        sensor_of=[p.sensor_id for p in points],
        flexible=np.array([kinds[p.sensor_id] == "flexible" for p in points], dtype=bool),
        nominal=np.array(
            [[p.nominal_x, p.nominal_y, p.nominal_z] for p in points], dtype=float
        ).reshape(-1, 3),
        tol=tol,
        tol_lists=tol.tolist(),
        datum={p.rps_role: k for k, p in enumerate(points) if p.rps_role is not None},
    )


def _load_poses(session: Session, ids: Sequence[int]) -> dict[int, _Pose]:
    rows = session.execute(
        select(Calibration.id, Calibration.T, Calibration.kind, Calibration.result).where(
            Calibration.id.in_(ids)
        )
    ).all()
    out = {}
    for cal_id, T, kind, result in rows:
        robot = None
        if kind == "robot":
            from backend.engine.robot_calibration import RobotCalibration

            robot = RobotCalibration.from_json(result["robot"])
        out[cal_id] = _Pose(cal_id, np.asarray(T, dtype=float), kind, robot)
    return out


def _load_offsets(session: Session, offset_set_id: int, station: _StationData) -> FloatArray:
    values = {
        pid: (dx, dy, dz)
        for pid, dx, dy, dz in session.execute(
            select(OffsetValue.point_id, OffsetValue.dx, OffsetValue.dy, OffsetValue.dz).where(
                OffsetValue.offset_set_id == offset_set_id
            )
        )
    }
    return np.array(
        [values.get(pid, (0.0, 0.0, 0.0)) for pid in station.point_ids], dtype=float
    ).reshape(-1, 3)


# --- the hot path's statements, straight to the driver ----------------------------------

#: What is in force, per sensor of the station, and in the same round trip the product
#: this (serial, cycle) already is and the product this Idempotency-Key already stored
#: (at most one of each: both are unique). Parameters: serial, cycle, key, station name.
_VERSION_SQL = (
    "SELECT st.id, st.created_at, se.id, c.id, c.created_at, os.id, os.created_at, "
    "p.id, p.request_hash, ir.product_id, ir.request_hash "
    "FROM stations st JOIN sensors se ON se.station_id = st.id "
    "LEFT JOIN active_calibrations ac ON ac.sensor_id = se.id "
    "LEFT JOIN calibrations c ON c.id = ac.calibration_id "
    "LEFT JOIN active_offset_sets ao ON ao.station_id = st.id "
    "LEFT JOIN offset_sets os ON os.id = ao.offset_set_id "
    "LEFT JOIN products p ON p.station_id = st.id AND p.serial = ? AND p.cycle = ? "
    "LEFT JOIN idempotency_records ir ON ir.key = ? "
    "WHERE st.name = ?"
)
_KEY_SQL = "SELECT product_id, request_hash FROM idempotency_records WHERE key = ?"
_PRODUCT_COLUMNS = (
    "station_id",
    "serial",
    "cycle",
    "measured_at",
    "received_at",
    "ok",
    '"T_work_base"',
    "rps_residuals",
    "calibration_ids",
    "offset_set_id",
    "raw",
    "request_hash",
)
_POINT_COLUMNS = (
    "product_id",
    "point_id",
    "measured_at",
    "calibration_id",
    *(f"{kind}_{a}" for kind in ("raw", "base", "work", "comp", "dev") for a in AXES),
    "ok",
)
_PRODUCT_SQL = (
    f"INSERT INTO products ({', '.join(_PRODUCT_COLUMNS)}) "
    f"VALUES ({', '.join('?' * len(_PRODUCT_COLUMNS))})"
)
_POINT_SQL = (
    f"INSERT INTO point_measurements ({', '.join(_POINT_COLUMNS)}) "
    f"VALUES ({', '.join('?' * len(_POINT_COLUMNS))})"
)
#: PostgreSQL: a product's point rows in one statement, each column an array (a multi-row
#: VALUES of 58 x 20 parameters costs psycopg more to parse than the insert itself).
_POINT_UNNEST_SQL = (
    f"INSERT INTO point_measurements (product_id, measured_at, point_id, calibration_id, "
    f"{', '.join(_POINT_COLUMNS[4:])}) SELECT %s, %s, u.* FROM unnest(%s::integer[], "
    f"%s::integer[], {', '.join(['%s::float8[]'] * 15)}, %s::boolean[]) AS u"
)
_KEY_INSERT_SQL = (
    "INSERT INTO idempotency_records (key, request_hash, product_id, created_at) "
    "VALUES (?, ?, ?, ?)"
)


@dataclass(frozen=True)
class _Dialect:
    """The hot path's SQL in the driver's parameter style, and how it binds times."""

    version: str
    key: str
    product: str
    point: str
    key_insert: str
    daily: str
    returning: bool
    arrays: bool  # a product's rows as arrays in one statement (PostgreSQL)
    stamp: Any  # datetime -> what the driver gets for a ``Stamp`` column


_DIALECTS: dict[str, _Dialect] = {}


def _dialect(dialect: Dialect) -> _Dialect:
    known = _DIALECTS.get(dialect.name)
    if known is not None:
        return known
    qmark = dialect.paramstyle == "qmark"

    def sql(text: str) -> str:
        return text if qmark else text.replace("?", "%s")

    processor = Product.__table__.c.measured_at.type.dialect_impl(dialect).bind_processor(dialect)
    returning = dialect.name != "sqlite"
    arrays = dialect.name == "postgresql"
    made = _Dialect(
        version=sql(_VERSION_SQL),
        key=sql(_KEY_SQL),
        product=sql(_PRODUCT_SQL) + (" RETURNING id" if returning else ""),
        point=_POINT_UNNEST_SQL if arrays else sql(_POINT_SQL),
        key_insert=sql(_KEY_INSERT_SQL),
        daily=daily_upsert_unnest_sql()
        if dialect.name == "postgresql"
        else sql(daily_upsert_sql()),
        returning=returning,
        arrays=arrays,
        stamp=processor if processor is not None else (lambda moment: moment),
    )
    _DIALECTS[dialect.name] = made
    return made


def _array(values: Sequence[float] | Sequence[int]) -> str:
    """A PostgreSQL array literal of finite numbers, exact: msgspec writes each double as
    the shortest text that reads back as the same double (as ``repr`` does; PostgreSQL
    reads it so), the whole list in one C call. psycopg's list dumper inspects every
    element, and ``",".join(map(repr, ...))`` cost 0.9 ms a product, more than the insert."""
    return "{" + _NUMBERS.encode(values)[1:-1].decode("ascii") + "}"


def _index_readings(readings: Sequence[Reading], station: _StationData) -> list[int]:
    """Per point (in point order) the index of its reading; unknown, repeated or missing
    points are refused."""
    order = [-1] * len(station.point_ids)
    for i, reading in enumerate(readings):
        k = station.index_of.get(reading.point)
        if k is None:
            raise InvalidError(f"unknown point {reading.point!r}", f"readings[{i}].point")
        if order[k] >= 0:
            raise InvalidError(f"point {reading.point!r} is given twice", f"readings[{i}].point")
        order[k] = i
    missing = [station.point_names[k] for k, i in enumerate(order) if i < 0]
    if missing:
        raise InvalidError(f"readings missing for points {', '.join(missing)}", "readings")
    return order


def _flange_poses(values: Sequence[tuple[int, Any]]) -> FloatArray:
    """The flange poses of the flexible readings (m, 4, 4), validated as
    ``frames.parse_pose`` does.

    4x4 matrices are checked and projected onto SO(3) as one stack (a product has some
    fifty: one at a time costs more than the rest of the ingest); a pose the batch check
    refuses, and every ``xyzabc`` pose, goes through ``parse_pose`` itself, which raises
    the error naming ``readings[i].T_base_flange``.
    """
    if not values:
        return np.empty((0, 4, 4))
    try:
        whole = np.asarray([value for _, value in values], dtype=float)
    except (TypeError, ValueError):
        whole = None
    if whole is not None and whole.shape == (len(values), 4, 4):
        stack = list(enumerate(whole))
    else:
        stack = []
        for k, (_, value) in enumerate(values):
            try:
                T = np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                continue  # parse_pose names what is wrong
            if T.shape == (4, 4):
                stack.append((k, T))
    out: list[FloatArray | None] = [None] * len(values)
    if stack:
        T = np.stack([T for _, T in stack])
        R = T[:, :3, :3]
        error = np.abs(np.swapaxes(R, 1, 2) @ R - np.eye(3)).max(axis=(1, 2))
        fine = (
            np.isfinite(T).all(axis=(1, 2))
            & (np.abs(T[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(axis=1) <= 1e-9)
            & (error <= ORTHONORMALITY_TOLERANCE)
            & (np.linalg.det(R) > 0)
        )
        if fine.all() and len(stack) == len(values):
            U, _, Vt = np.linalg.svd(R)
            sign = np.sign(np.linalg.det(U @ Vt))
            U[:, :, 2] *= sign[:, None]
            T = T.copy()
            T[:, :3, :3] = U @ Vt
            return T
        U, _, Vt = np.linalg.svd(R)
        sign = np.sign(np.linalg.det(U @ Vt))
        U[:, :, 2] *= sign[:, None]
        projected = T.copy()
        projected[:, :3, :3] = U @ Vt
        for (k, _), ok, P in zip(stack, fine, projected, strict=True):
            if ok:
                out[k] = P
    return np.stack(
        [
            pose
            if pose is not None
            else parse_pose(values[k][1], f"readings[{values[k][0]}].T_base_flange")
            for k, pose in enumerate(out)
        ]
    )


def _corrected(
    flange: FloatArray,
    flexible: Sequence[int],
    ordered: Sequence[Reading],
    order: Sequence[int],
    station: _StationData,
    poses: Mapping[int, _Pose],
) -> FloatArray:
    """The flange poses where the robot really put the flange, when a robot calibration
    (issue 9, ``kind="robot"``) is in force for the flexible sensor: the calibrated chain's
    forward kinematics of the reading's ``joints_deg`` if given, else of the joints the
    nominal inverse kinematics gives for the reported pose
    (:meth:`~backend.engine.robot_calibration.RobotCalibration.corrected_flange_poses`).
    Without one, the reported poses as they are (the paper's Eq. 1)."""
    out = flange
    for sensor_id in {station.sensor_of[k] for k in flexible}:
        robot = poses[sensor_id].robot
        if robot is None:
            continue
        if out is flange:
            out = flange.copy()
        mine = [j for j, k in enumerate(flexible) if station.sensor_of[k] == sensor_id]
        given = [j for j in mine if ordered[flexible[j]].joints_deg is not None]
        solved = [j for j in mine if ordered[flexible[j]].joints_deg is None]
        try:
            if given:
                Q = np.array([ordered[flexible[j]].joints_deg for j in given], dtype=float)
                out[given] = robot.flange_poses_from_joints(Q)
            if solved:
                out[solved] = robot.corrected_flange_poses(flange[solved])
        except InputError:
            # Name the reading: redo them one at a time.
            for j in mine:
                reading, i = ordered[flexible[j]], order[flexible[j]]
                try:
                    if reading.joints_deg is not None:
                        robot.flange_poses_from_joints(np.array([reading.joints_deg], dtype=float))
                    else:
                        robot.corrected_flange_pose(flange[j])
                except InputError as exc:
                    field_name = "joints_deg" if reading.joints_deg is not None else "T_base_flange"
                    raise InvalidError(
                        f"the robot calibration gives no flange pose: {exc.message}",
                        f"readings[{i}].{field_name}",
                    ) from exc
            raise
    return out


def _rows(connection: Connection, statement: str, parameters: tuple[Any, ...]) -> list[Any]:
    return list(connection.exec_driver_sql(statement, parameters).fetchall())


def ingest_product(
    session: Session,
    station_name: str,
    serial: str,
    cycle: int,
    measured_at: datetime | None,
    readings: Sequence[Reading],
    body: Mapping[str, Any],
    idempotency_key: str | None = None,
) -> IngestAnswer:
    """Inspect and store one product; a retry of a stored one answers it again.

    Raises
    ------
    ConflictError
        The key or (station, serial, cycle) was used with another body, or a sensor has
        no active calibration.
    InvalidError
        Unknown, repeated or missing points; a flange pose where none belongs or missing.
    InputError
        From the engine: a bad pose, a degenerate 3-2-1 datum.
    """
    canonical, body_json = _canonical(serial, body)
    digest = hashlib.sha256(canonical).hexdigest()
    session.flush()  # the statements below go past the ORM: let them see its pending rows
    connection = session.connection()
    sql = _dialect(connection.dialect)
    in_force = _rows(connection, sql.version, (serial, cycle, idempotency_key, station_name))
    if idempotency_key is not None:
        if in_force:
            record = [row[9:11] for row in in_force[:1] if row[9] is not None]
        else:  # no such station (or no sensors): the key may still be another request's
            record = _rows(connection, sql.key, (idempotency_key,))
        if record:
            product_id, stored_hash = record[0]
            if not _same_request(stored_hash, digest, serial, body):
                raise ConflictError(
                    "this Idempotency-Key was used for another request", "Idempotency-Key"
                )
            return _replay(session, product_id)

    if not in_force:
        get_station(session, station_name)  # 404 for an unknown station
        raise InvalidError(f"station {station_name!r} has no sensors", "station")
    station_id, station_stamp = in_force[0][0], in_force[0][1]
    if in_force[0][7] is not None:
        product_id, stored_hash = in_force[0][7], in_force[0][8]
        if not _same_request(stored_hash, digest, serial, body):
            raise ConflictError(
                f"product {serial!r} cycle {cycle} is stored with other readings", "cycle"
            )
        if idempotency_key is not None:
            connection.exec_driver_sql(
                sql.key_insert,
                (idempotency_key, digest, product_id, sql.stamp(datetime.now(UTC))),
            )
        return _replay(session, product_id)

    cache = _cache_of(connection.engine)
    station = cache.stations.get((station_id, station_stamp))
    if station is None:
        station = _load_station(session, station_id, station_name)
        _remember(cache.stations, (station_id, station_stamp), station, cache.lock)
    active = {row[2]: (row[3], row[4]) for row in in_force}
    found = {
        sensor_id: cache.poses.get((cal_id, stamp))
        for sensor_id, (cal_id, stamp) in active.items()
        if cal_id is not None
    }
    missing_poses = [active[sensor_id][0] for sensor_id, pose in found.items() if pose is None]
    if missing_poses:
        loaded = _load_poses(session, missing_poses)
        for sensor_id, pose in found.items():
            if pose is None:
                cal_id, stamp = active[sensor_id]
                found[sensor_id] = loaded[cal_id]
                _remember(cache.poses, (cal_id, stamp), loaded[cal_id], cache.lock)
    poses: dict[int, _Pose] = {s: pose for s, pose in found.items() if pose is not None}
    offset_set_id, offset_stamp = in_force[0][5], in_force[0][6]

    order = _index_readings(readings, station)
    ordered = [readings[i] for i in order]
    n = len(order)
    flexible: list[int] = []
    for k, reading in enumerate(ordered):
        i = order[k]
        sensor_id = station.sensor_of[k]
        if sensor_id not in poses:
            raise ConflictError(
                f"sensor {station.sensor_names[sensor_id]!r} has no active calibration",
                f"readings[{i}].point",
            )
        if reading.sensor is not None and reading.sensor != station.sensor_names[sensor_id]:
            raise InvalidError(
                f"point {station.point_names[k]!r} is measured by sensor "
                f"{station.sensor_names[sensor_id]!r}, not {reading.sensor!r}",
                f"readings[{i}].sensor",
            )
        field_name = f"readings[{i}].T_base_flange"
        if station.flexible[k]:
            if reading.T_base_flange is None:
                raise InvalidError("a flexible-sensor reading needs the flange pose", field_name)
            flexible.append(k)
        elif reading.T_base_flange is not None:
            raise InvalidError("a stationary-sensor reading has no flange pose", field_name)
        elif reading.joints_deg is not None:
            raise InvalidError(
                "a stationary-sensor reading has no robot joints", f"readings[{i}].joints_deg"
            )

    raw = np.array([r.p_sensor_mm for r in ordered], dtype=float).reshape(n, 3)
    # Eq. 1-2 for every point at once: p_base = R p_sensor + t with [R | t] =
    # T_base_flange T_flange_sensor (flexible) or T_base_sensor (stationary).
    T_base_sensor = np.empty((n, 4, 4))
    for k in range(n):
        if not station.flexible[k]:
            T_base_sensor[k] = poses[station.sensor_of[k]].T
    if flexible:
        flange = _flange_poses([(order[k], ordered[k].T_base_flange) for k in flexible])
        flange = _corrected(flange, flexible, ordered, order, station, poses)
        T_flange_sensor = np.stack([poses[station.sensor_of[k]].T for k in flexible])
        T_base_sensor[flexible] = flange @ T_flange_sensor
    base = np.einsum("nij,nj->ni", T_base_sensor[:, :3, :3], raw) + T_base_sensor[:, :3, 3]

    nominal = station.nominal
    try:
        frame = solve_321(
            {role: nominal[k] for role, k in station.datum.items()},
            {role: base[k] for role, k in station.datum.items()},
            method=WORKPIECE_METHOD,
        )
    except InputError as exc:
        raise InvalidError(
            f"the locating points give no workpiece frame: {exc.message}", "readings"
        ) from exc
    T_work_base = frame.T_work_base
    work = base @ T_work_base[:3, :3].T + T_work_base[:3, 3]
    if offset_set_id is not None:
        key = (offset_set_id, offset_stamp, station.id)
        offsets_mm = cache.offsets.get(key)
        if offsets_mm is None:
            offsets_mm = _load_offsets(session, offset_set_id, station)
            _remember(cache.offsets, key, offsets_mm, cache.lock)
    else:
        offsets_mm = np.zeros((n, 3))
    comp = compensate(work, offsets_mm)
    dev = comp - nominal
    point_ok = np.all(np.abs(dev) <= station.tol, axis=1)

    moment = _as_utc(measured_at) if measured_at is not None else datetime.now(UTC)
    stamp = sql.stamp(moment)
    calibration_of_point = [poses[s].id for s in station.sensor_of]
    used = dict(sorted({station.sensor_names[s]: poses[s].id for s in station.sensor_of}.items()))
    T_work_base_list = as_nested_list(T_work_base)
    ok = bool(point_ok.all())
    product_row = (
        station.id,
        serial,
        cycle,
        stamp,
        sql.stamp(datetime.now(UTC)),
        ok,
        json.dumps(T_work_base_list),
        json.dumps({role: [float(v) for v in r] for role, r in frame.residuals_mm.items()}),
        json.dumps(used),
        offset_set_id,
        body_json.decode("utf-8"),
        digest,
    )
    # Everything but the product's id is built before the writer's turn (SQLite: one
    # writer at a time across processes, so what is done holding it is what limits them).
    values = np.concatenate([raw, base, work, comp, dev], axis=1)
    oks = point_ok.tolist()
    d = dev.tolist()
    day = day_of(moment)
    if sql.arrays:
        by_point = np.argsort(station.point_ids, kind="stable")
        d_sorted = dev[by_point]
        point_arrays = (
            _array(station.point_ids),
            _array(calibration_of_point),
            *map(_array, values.T.tolist()),
            "{" + ",".join("t" if ok else "f" for ok in oks) + "}",
        )
        daily_arrays = (
            _array([station.point_ids[k] for k in by_point]),
            _array([0 if oks[k] else 1 for k in by_point]),
            *map(
                _array,
                np.concatenate([d_sorted, d_sorted**2, d_sorted, d_sorted], axis=1).T.tolist(),
            ),
        )
    else:
        rows = values.tolist()
        point_rows = [
            (pid, stamp, calibration_of_point[k], *rows[k], oks[k])
            for k, pid in enumerate(station.point_ids)
        ]
        squares = (dev * dev).tolist()
        daily_rows = sorted(
            (pid, day, 1, 0 if oks[k] else 1, *d[k], *squares[k], *d[k], *d[k])
            for k, pid in enumerate(station.point_ids)
        )
    work_l, comp_l = work.tolist(), comp.tolist()
    answer = {
        "product_id": None,
        "station": station.name,
        "serial": serial,
        "cycle": cycle,
        "measured_at": moment.isoformat(),
        "ok": ok,
        "calibration_ids": used,
        "offset_set_id": offset_set_id,
        "T_work_base": T_work_base_list,
        "points": [
            {
                "point": name,
                "ok": oks[k],
                "work_mm": work_l[k],
                "compensated_mm": comp_l[k],
                "deviation_mm": d[k],
                "tolerance_mm": station.tol_lists[k],
            }
            for k, name in enumerate(station.point_names)
        ],
    }

    _hold_writer(session, cache)
    result = connection.exec_driver_sql(sql.product, product_row)
    product_id = int(result.scalar_one() if sql.returning else result.lastrowid)
    answer["product_id"] = product_id
    shard = daily_shard(connection.dialect.name, product_id)
    if sql.arrays:
        connection.exec_driver_sql(sql.point, (product_id, stamp, *point_arrays))
    else:
        connection.exec_driver_sql(sql.point, [(product_id, *row) for row in point_rows])
    if idempotency_key is not None:
        connection.exec_driver_sql(
            sql.key_insert, (idempotency_key, digest, product_id, sql.stamp(datetime.now(UTC)))
        )
    # Last, so that the rollup rows' locks (PostgreSQL) are held only until the commit.
    if sql.arrays:
        connection.exec_driver_sql(sql.daily, (day, shard, *daily_arrays))
    else:
        connection.exec_driver_sql(
            sql.daily, [(pid, on, shard, *sums) for pid, on, *sums in daily_rows]
        )
    return IngestAnswer(answer, replayed=False)
