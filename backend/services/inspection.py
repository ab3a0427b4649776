"""Inspection of one product: the PLC's raw readings to judged work-frame points, stored.

The use case, in order: what is in force is read in one round trip (``db.ingest``); a
retry is answered from the stored product (:mod:`backend.services.idempotency`); the
readings are checked against the station (every point once, by its sensor, a flange
pose where the flexible sensor took it); the engine judges the product
(:func:`backend.engine.judging.judge_product`: Eq. 1-2, the 3-2-1 frame, Eq. 25,
tolerances); its rows and its answer are built; then, holding the writer's turn on
SQLite (:mod:`backend.services.writer_lock`), the product row, its point rows, the key
record and the day-rollup upserts are written, the upserts last so that concurrent
products hold the rollup rows' locks (PostgreSQL) only for their commit. Rows that never
change come from :mod:`backend.services.ingest_cache`.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend.engine.frames import (
    ORTHONORMALITY_TOLERANCE,
    FloatArray,
    as_nested_list,
    parse_pose,
)
from backend.engine.judging import ReadingError, judge_product
from backend.services.errors import ConflictError, InvalidError, NotFoundError
from backend.services.idempotency import ProductRequest, request_document
from backend.services.ingest_cache import Pose, StationData, cache_of
from backend.services.rollups import (
    daily_shard,
    daily_upsert_sql,
    daily_upsert_unnest_sql,
    day_of,
)
from backend.services.stations import get_station
from backend.services.times import utc
from backend.services.writer_lock import hold_writer, writing
from db.ingest import (
    ProductRow,
    array_literal,
    bool_array_literal,
    ingest_sql,
    product_points,
)
from db.models import Product, Station


@dataclass(frozen=True)
class Reading:
    """One point's raw reading: ``p_sensor_mm`` in its sensor's frame.

    ``T_base_flange`` (a 4x4 list or ``{"xyzabc" | "xyzwpr" | "xyzq": [...]}``) is the
    flange pose the robot reported when the flexible sensor took the reading; stationary
    readings have none.
    ``sensor``, when given, must be the sensor the station assigns to the point.
    ``joints_deg`` (6,), optional on flexible readings, are the robot's joints at the
    reading: a robot model in force then gives the flange pose from them (else from
    the nominal inverse kinematics of ``T_base_flange``).
    """

    point: str
    p_sensor_mm: tuple[float, float, float]
    T_base_flange: Any = None
    sensor: str | None = None
    joints_deg: tuple[float, ...] | None = None


@dataclass(frozen=True)
class IngestAnswer:
    """What the route answers: the product's judgement, and whether it was a replay."""

    body: dict[str, Any]
    replayed: bool


def _answer(
    product_id: int | None,
    station: str,
    serial: str,
    cycle: int,
    measured_at: datetime,
    ok: bool,
    calibration_ids: Mapping[str, int],
    offset_set_id: int | None,
    robot_model_id: int | None,
    T_work_base: list[list[float]],
    points: Iterable[tuple[str, bool, list[float], list[float], list[float], list[float]]],
) -> dict[str, Any]:
    """The answer the PLC gets for a product (a ``ProductPublic``): OK/NOK per point and
    overall; ``points`` are (name, ok, work, compensated, deviation, tolerance) per point."""
    return {
        "product_id": product_id,
        "station": station,
        "serial": serial,
        "cycle": cycle,
        "measured_at": utc(measured_at).isoformat(),
        "ok": ok,
        "calibration_ids": calibration_ids,
        "offset_set_id": offset_set_id,
        "robot_model_id": robot_model_id,
        "T_work_base": T_work_base,
        "points": [
            {
                "point": name,
                "ok": point_ok,
                "work_mm": work,
                "compensated_mm": compensated,
                "deviation_mm": deviation,
                "tolerance_mm": tolerance,
            }
            for name, point_ok, work, compensated, deviation, tolerance in points
        ],
    }


def product_answer(session: Session, product: Product, station: Station) -> dict[str, Any]:
    """The answer for a stored product, from its rows."""
    rows = product_points(session, product.id)
    return _answer(
        product.id,
        station.name,
        product.serial,
        product.cycle,
        product.measured_at,
        product.ok,
        product.calibration_ids,
        product.offset_set_id,
        product.robot_model_id,
        product.T_work_base,
        (
            (
                row.name,
                row.ok,
                [row.work_x, row.work_y, row.work_z],
                [row.comp_x, row.comp_y, row.comp_z],
                [row.dev_x, row.dev_y, row.dev_z],
                [row.tol_x, row.tol_y, row.tol_z],
            )
            for row in rows
        ),
    )


def products_of(session: Session, station_name: str, serial: str) -> list[dict[str, Any]]:
    """The answers for every stored cycle of ``serial`` on a station, oldest first (404:
    no such station or product)."""
    station = get_station(session, station_name)
    products = session.scalars(
        select(Product)
        .where(Product.station_id == station.id, Product.serial == serial)
        .order_by(Product.cycle)
    ).all()
    if not products:
        raise NotFoundError(f"no product {serial!r} on station {station_name!r}", "serial")
    return [product_answer(session, product, station) for product in products]


def _replay(session: Session, product_id: int) -> IngestAnswer:
    product = session.get(Product, product_id)
    assert product is not None  # the foreign key guarantees it
    station = session.get(Station, product.station_id)
    assert station is not None
    return IngestAnswer(product_answer(session, product, station), replayed=True)


@dataclass(frozen=True)
class ProductPost:
    """One product post as received: ``body`` is the validated request's JSON form
    (:func:`~backend.services.idempotency.request_document` changes it)."""

    station: str
    serial: str
    cycle: int
    measured_at: datetime | None
    readings: Sequence[Reading]
    body: dict[str, Any]
    idempotency_key: str | None = None


def record_product(session: Session, post: ProductPost) -> IngestAnswer:
    """:func:`ingest_product` committed, holding the SQLite writer's turn. A concurrent
    retry that stored the product first is answered from it."""
    document = request_document(post.body)
    for attempt in range(2):
        try:
            with writing(session):
                answer = ingest_product(
                    session,
                    post.station,
                    post.serial,
                    post.cycle,
                    post.measured_at,
                    post.readings,
                    document,
                    post.idempotency_key,
                )
                session.commit()
            return answer
        except IntegrityError:
            session.rollback()
            if attempt == 1:
                raise
    raise AssertionError("unreachable")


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
    """Inspect and store one product (not committed); a retry of a stored one answers it
    again.

    Raises
    ------
    ConflictError
        The key or (station, serial, cycle) was used with another body, or a sensor has
        no active calibration.
    InvalidError
        Unknown, repeated or missing points; a flange pose where none belongs or missing;
        no flange pose from the robot model in force; no workpiece frame.
    InputError
        From the engine: a bad pose.
    """
    request = ProductRequest.of(serial, body)
    session.flush()  # the statements below go past the ORM: let them see its pending rows
    connection = session.connection()
    sql = ingest_sql(connection.dialect, daily_upsert_sql, daily_upsert_unnest_sql)
    in_force = sql.in_force(connection, serial, cycle, idempotency_key, station_name)
    if idempotency_key is not None:
        # No such station (or no sensors): the key may still be another request's.
        record = in_force[0] if in_force else sql.key_record(connection, idempotency_key)
        if record is not None and record.key_product_id is not None:
            request.check_key(record.key_hash)
            return _replay(session, record.key_product_id)
    if not in_force:
        get_station(session, station_name)  # 404 for an unknown station
        raise InvalidError(f"station {station_name!r} has no sensors", "station")
    first = in_force[0]
    if first.product_id is not None:
        request.check_cycle(first.product_hash, cycle)
        if idempotency_key is not None:
            sql.insert_key(connection, idempotency_key, request.digest, first.product_id, _now())
        return _replay(session, first.product_id)

    cache = cache_of(connection.engine)
    station = cache.station(session, first.station_id, first.station_created_at, station_name)
    poses = cache.poses_in_force(
        session,
        {
            row.sensor_id: (row.calibration_id, row.calibration_created_at)
            for row in in_force
            if row.calibration_id is not None
        },
    )
    offsets = (
        None
        if first.offset_set_id is None
        else cache.offsets_of(session, first.offset_set_id, first.offset_set_created_at, station)
    )

    order = _index_readings(readings, station)
    ordered = [readings[i] for i in order]
    flexible = _check_readings(ordered, order, station, poses)
    raw = np.array([r.p_sensor_mm for r in ordered], dtype=float).reshape(len(order), 3)
    robot = (
        None
        if first.robot_model_id is None
        else cache.robot_model(session, first.robot_model_id, first.robot_model_created_at)
    )
    try:
        judged = judge_product(
            raw,
            np.stack([poses[s].T for s in station.sensor_of]),
            flexible,
            _flange_poses([(order[k], ordered[k].T_base_flange) for k in flexible]),
            station.nominal,
            station.tol,
            station.datum,
            offsets,
            None if robot is None else [robot] * len(flexible),
            [ordered[k].joints_deg for k in flexible],
        )
    except ReadingError as exc:
        where = "readings" if exc.point is None else f"readings[{order[exc.point]}].{exc.part}"
        raise InvalidError(exc.message, where) from exc

    moment = utc(measured_at) if measured_at is not None else datetime.now(UTC)
    stamp = sql.stamp(moment)
    calibration_of_point = [poses[s].id for s in station.sensor_of]
    used = dict(sorted({station.sensor_names[s]: poses[s].id for s in station.sensor_of}.items()))
    T_work_base = as_nested_list(judged.T_work_base)
    product_row = ProductRow(
        station_id=station.id,
        serial=serial,
        cycle=cycle,
        measured_at=stamp,
        received_at=sql.stamp(_now()),
        ok=judged.ok,
        T_work_base=json.dumps(T_work_base),
        rps_residuals=json.dumps(
            {role: [float(v) for v in r] for role, r in judged.rps_residuals_mm.items()}
        ),
        calibration_ids=json.dumps(used),
        offset_set_id=first.offset_set_id,
        robot_model_id=first.robot_model_id,
        raw=request.body_json.decode("utf-8"),
        request_hash=request.digest,
    )
    # Everything but the product's id is built before the writer's turn (SQLite: one
    # writer at a time across processes, so what is done holding it is what limits them).
    oks = judged.point_ok.tolist()
    deviation = judged.deviation_mm.tolist()
    values = np.concatenate(
        [raw, judged.base_mm, judged.work_mm, judged.compensated_mm, judged.deviation_mm], axis=1
    )
    day = day_of(moment)
    if sql.arrays:
        by_point = np.argsort(station.point_ids, kind="stable")
        d_sorted = judged.deviation_mm[by_point]
        point_rows: Any = (
            stamp,
            array_literal(station.point_ids),
            array_literal(calibration_of_point),
            *map(array_literal, values.T.tolist()),
            bool_array_literal(oks),
        )
        daily_rows: Any = (
            array_literal([station.point_ids[k] for k in by_point]),
            array_literal([0 if oks[k] else 1 for k in by_point]),
            *map(
                array_literal,
                np.concatenate([d_sorted, d_sorted**2, d_sorted, d_sorted], axis=1).T.tolist(),
            ),
        )
    else:
        rows = values.tolist()
        point_rows = [
            (pid, stamp, calibration_of_point[k], *rows[k], oks[k])
            for k, pid in enumerate(station.point_ids)
        ]
        squares = (judged.deviation_mm * judged.deviation_mm).tolist()
        daily_rows = sorted(
            (
                pid,
                day,
                1,
                0 if oks[k] else 1,
                *deviation[k],
                *squares[k],
                *deviation[k],
                *deviation[k],
            )
            for k, pid in enumerate(station.point_ids)
        )
    answer = _answer(
        None,
        station.name,
        serial,
        cycle,
        moment,
        judged.ok,
        used,
        first.offset_set_id,
        first.robot_model_id,
        T_work_base,
        zip(
            station.point_names,
            oks,
            judged.work_mm.tolist(),
            judged.compensated_mm.tolist(),
            deviation,
            station.tol_lists,
            strict=True,
        ),
    )

    hold_writer(session)
    product_id = sql.insert_product(connection, product_row)
    answer["product_id"] = product_id
    sql.insert_points(connection, product_id, point_rows)
    if idempotency_key is not None:
        sql.insert_key(connection, idempotency_key, request.digest, product_id, _now())
    # Last, so that the rollup rows' locks (PostgreSQL) are held only until the commit.
    sql.add_to_daily(connection, day, daily_shard(connection.dialect.name, product_id), daily_rows)
    return IngestAnswer(answer, replayed=False)


def _now() -> datetime:
    return datetime.now(UTC)


def _index_readings(readings: Sequence[Reading], station: StationData) -> list[int]:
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


def _check_readings(
    ordered: Sequence[Reading],
    order: Sequence[int],
    station: StationData,
    poses: Mapping[int, Pose],
) -> list[int]:
    """The indices of the flexible points, once every reading is known to fit its point:
    its sensor has a calibration in force and is the one named, and it has a flange pose
    (and maybe joints) if and only if the flexible sensor took it."""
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
    return flexible


def _flange_poses(values: Sequence[tuple[int, Any]]) -> FloatArray:
    """The flange poses of the flexible readings (m, 4, 4), validated as
    ``frames.parse_pose`` does.

    4x4 matrices are checked and projected onto SO(3) as one stack (a product has some
    fifty: one at a time costs more than the rest of the ingest); a pose the batch check
    refuses, and every pose given as a mapping (``xyzabc``, ``xyzwpr``, ``xyzq``), goes
    through ``parse_pose`` itself, which raises the error naming
    ``readings[i].T_base_flange``.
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
