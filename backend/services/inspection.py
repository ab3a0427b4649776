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
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np
from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from backend.engine.compensation import compensate
from backend.engine.errors import InputError
from backend.engine.frames import (
    ORTHONORMALITY_TOLERANCE,
    FloatArray,
    as_nested_list,
    parse_pose,
    transform_points,
)
from backend.engine.unification import base_from_flexible, base_from_stationary
from backend.engine.workpiece import solve_321
from backend.services.errors import ConflictError, InvalidError
from backend.services.rollups import add_to_daily
from backend.services.stations import get_station
from db.models import (
    ActiveCalibration,
    ActiveOffsetSet,
    Calibration,
    FeaturePoint,
    IdempotencyRecord,
    OffsetValue,
    PointMeasurement,
    Product,
    Sensor,
    Station,
)

AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Reading:
    """One point's raw reading: ``p_sensor_mm`` in its sensor's frame.

    ``T_base_flange`` (a 4x4 list or ``{"xyzabc": [...]}``) is the flange pose the robot
    reported when the flexible sensor took the reading; stationary readings have none.
    ``sensor``, when given, must be the sensor the station assigns to the point.
    """

    point: str
    p_sensor_mm: tuple[float, float, float]
    T_base_flange: Any = None
    sensor: str | None = None


def request_hash(serial: str, body: Mapping[str, Any]) -> str:
    """SHA-256 of the canonical JSON of the serial and the request body."""
    canonical = json.dumps({"serial": serial, "body": body}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()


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


def _index_readings(
    readings: Sequence[Reading], points: Sequence[Any]
) -> dict[int, tuple[int, Reading]]:
    """Readings by point id; unknown, repeated or missing points are refused."""
    by_name = {p.name: p for p in points}
    indexed: dict[int, tuple[int, Reading]] = {}
    for i, reading in enumerate(readings):
        point = by_name.get(reading.point)
        if point is None:
            raise InvalidError(f"unknown point {reading.point!r}", f"readings[{i}].point")
        if point.id in indexed:
            raise InvalidError(f"point {reading.point!r} is given twice", f"readings[{i}].point")
        indexed[point.id] = (i, reading)
    missing = [p.name for p in points if p.id not in indexed]
    if missing:
        raise InvalidError(f"readings missing for points {', '.join(missing)}", "readings")
    return indexed


def _active_poses(session: Session, sensor_ids: Sequence[int]) -> dict[int, tuple[int, FloatArray]]:
    """``{sensor id: (calibration id, pose 4x4)}`` of the calibrations in force."""
    rows = session.execute(
        select(Calibration.sensor_id, Calibration.id, Calibration.T)
        .join(ActiveCalibration, ActiveCalibration.calibration_id == Calibration.id)
        .where(Calibration.sensor_id.in_(sensor_ids))
    ).all()
    return {sensor_id: (cal_id, np.asarray(T, dtype=float)) for sensor_id, cal_id, T in rows}


def _active_offsets(session: Session, station_id: int) -> tuple[int | None, dict[int, FloatArray]]:
    offset_set_id = session.scalar(
        select(ActiveOffsetSet.offset_set_id).where(ActiveOffsetSet.station_id == station_id)
    )
    if offset_set_id is None:
        return None, {}
    values = session.execute(
        select(OffsetValue.point_id, OffsetValue.dx, OffsetValue.dy, OffsetValue.dz).where(
            OffsetValue.offset_set_id == offset_set_id
        )
    ).all()
    return offset_set_id, {pid: np.array([dx, dy, dz]) for pid, dx, dy, dz in values}


def _flange_poses(values: Sequence[tuple[int, Any]]) -> list[FloatArray]:
    """The flange poses of the flexible readings, validated as ``frames.parse_pose`` does.

    4x4 matrices are checked and projected onto SO(3) as one stack (a product has some
    fifty: one at a time costs more than the rest of the ingest); a pose the batch check
    refuses, and every ``xyzabc`` pose, goes through ``parse_pose`` itself, which raises
    the error naming ``readings[i].T_base_flange``.
    """
    out: list[FloatArray | None] = [None] * len(values)
    stack = []
    for k, (_, value) in enumerate(values):
        try:
            T = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            continue  # parse_pose names what is wrong
        if T.shape == (4, 4):
            stack.append((k, T))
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
        U, _, Vt = np.linalg.svd(R)
        sign = np.sign(np.linalg.det(U @ Vt))
        U[:, :, 2] *= sign[:, None]
        projected = T.copy()
        projected[:, :3, :3] = U @ Vt
        for (k, _), ok, P in zip(stack, fine, projected, strict=True):
            if ok:
                out[k] = P
    return [
        pose
        if pose is not None
        else parse_pose(values[k][1], f"readings[{values[k][0]}].T_base_flange")
        for k, pose in enumerate(out)
    ]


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
    digest = request_hash(serial, body)
    if idempotency_key is not None:
        record = session.get(IdempotencyRecord, idempotency_key)
        if record is not None:
            if record.request_hash != digest:
                raise ConflictError(
                    "this Idempotency-Key was used for another request", "Idempotency-Key"
                )
            return _replay(session, record.product_id)
    station = get_station(session, station_name)
    existing = session.scalar(
        select(Product).where(
            Product.station_id == station.id, Product.serial == serial, Product.cycle == cycle
        )
    )
    if existing is not None:
        if existing.request_hash != digest:
            raise ConflictError(
                f"product {serial!r} cycle {cycle} is stored with other readings", "cycle"
            )
        if idempotency_key is not None:
            session.add(
                IdempotencyRecord(key=idempotency_key, request_hash=digest, product_id=existing.id)
            )
        return _replay(session, existing.id, station)

    points = session.execute(
        select(FeaturePoint.__table__)
        .where(FeaturePoint.station_id == station.id)
        .order_by(FeaturePoint.ordinal)
    ).all()
    sensors = {
        s.id: s
        for s in session.execute(select(Sensor.__table__).where(Sensor.station_id == station.id))
    }
    indexed = _index_readings(readings, points)
    poses = _active_poses(session, list(sensors))

    n = len(points)
    raw = np.empty((n, 3))
    calibration_of_point: list[int] = []
    flexible: list[tuple[int, int, Any]] = []
    stationary: list[int] = []
    for k, point in enumerate(points):
        i, reading = indexed[point.id]
        sensor = sensors[point.sensor_id]
        if sensor.id not in poses:
            raise ConflictError(
                f"sensor {sensor.name!r} has no active calibration", f"readings[{i}].point"
            )
        if reading.sensor is not None and reading.sensor != sensor.name:
            raise InvalidError(
                f"point {point.name!r} is measured by sensor {sensor.name!r}, "
                f"not {reading.sensor!r}",
                f"readings[{i}].sensor",
            )
        calibration_of_point.append(poses[sensor.id][0])
        raw[k] = reading.p_sensor_mm
        field = f"readings[{i}].T_base_flange"
        if sensor.kind == "flexible":
            if reading.T_base_flange is None:
                raise InvalidError("a flexible-sensor reading needs the flange pose", field)
            flexible.append((k, i, reading.T_base_flange))
        else:
            if reading.T_base_flange is not None:
                raise InvalidError("a stationary-sensor reading has no flange pose", field)
            stationary.append(k)

    base = np.empty((n, 3))
    flange = _flange_poses([(i, value) for _, i, value in flexible])
    for (k, _, _), T_base_flange in zip(flexible, flange, strict=True):
        T_flange_sensor = poses[points[k].sensor_id][1]
        base[k] = base_from_flexible(T_base_flange, T_flange_sensor, raw[k])
    for k in stationary:
        base[k] = base_from_stationary(poses[points[k].sensor_id][1], raw[k])

    nominal = np.array([[p.nominal_x, p.nominal_y, p.nominal_z] for p in points])
    datum = {p.rps_role: k for k, p in enumerate(points) if p.rps_role is not None}
    try:
        frame = solve_321(
            {role: nominal[k] for role, k in datum.items()},
            {role: base[k] for role, k in datum.items()},
        )
    except InputError as exc:
        raise InvalidError(
            f"the locating points give no workpiece frame: {exc.message}", "readings"
        ) from exc
    work = transform_points(frame.T_work_base, base)
    offset_set_id, offsets = _active_offsets(session, station.id)
    offsets_mm = np.array([offsets.get(p.id, np.zeros(3)) for p in points])
    comp = compensate(work, offsets_mm)
    dev = comp - nominal
    tol = np.array([[p.tol_x, p.tol_y, p.tol_z] for p in points])
    point_ok = np.all(np.abs(dev) <= tol, axis=1)

    moment = _as_utc(measured_at) if measured_at is not None else datetime.now(UTC)
    used = {sensors[p.sensor_id].name: calibration_of_point[k] for k, p in enumerate(points)}
    product = Product(
        station_id=station.id,
        serial=serial,
        cycle=cycle,
        measured_at=moment,
        ok=bool(point_ok.all()),
        T_work_base=as_nested_list(frame.T_work_base),
        rps_residuals={role: [float(v) for v in r] for role, r in frame.residuals_mm.items()},
        calibration_ids=dict(sorted(used.items())),
        offset_set_id=offset_set_id,
        raw=dict(body),
        request_hash=digest,
    )
    session.add(product)
    session.flush()
    values = {"raw": raw, "base": base, "work": work, "comp": comp, "dev": dev}
    session.execute(
        insert(PointMeasurement),
        [
            {
                "product_id": product.id,
                "point_id": p.id,
                "measured_at": moment,
                "calibration_id": calibration_of_point[k],
                **{
                    f"{kind}_{a}": float(v[k, j])
                    for kind, v in values.items()
                    for j, a in enumerate(AXES)
                },
                "ok": bool(point_ok[k]),
            }
            for k, p in enumerate(points)
        ],
    )
    add_to_daily(
        session,
        moment,
        [(p.id, dev[k], bool(point_ok[k])) for k, p in enumerate(points)],
    )
    if idempotency_key is not None:
        session.add(
            IdempotencyRecord(key=idempotency_key, request_hash=digest, product_id=product.id)
        )
    session.flush()
    answer = {
        "product_id": product.id,
        "station": station.name,
        "serial": serial,
        "cycle": cycle,
        "measured_at": moment.isoformat(),
        "ok": product.ok,
        "calibration_ids": product.calibration_ids,
        "offset_set_id": offset_set_id,
        "T_work_base": product.T_work_base,
        "points": [
            {
                "point": p.name,
                "ok": bool(point_ok[k]),
                "work_mm": work[k].tolist(),
                "compensated_mm": comp[k].tolist(),
                "deviation_mm": dev[k].tolist(),
                "tolerance_mm": tol[k].tolist(),
            }
            for k, p in enumerate(points)
        ],
    }
    return IngestAnswer(answer, replayed=False)
