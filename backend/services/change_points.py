"""Has a sensor moved? The change-point test of :mod:`backend.engine.change_point` per
sensor, on the station's stored products.

Per sensor the store gives, per product in production order (``measured_at``, then id),
the mean over the sensor's points of their position in the **robot base frame**
(``base_*``, mm): the point as the sensor's calibration in force placed it, before the
3-2-1 frame. A knocked sensor moves its own points there and no other sensor's; in the
work frame a knocked sensor that measures a locating point (S01-S03 of the paper's cell)
would move the frame, and so every other sensor's points, and the Eq. 25 offsets would
move them all at once. The test compares each product with the sensor's own reference
window, so the nominal, which is the same for every product, drops out: what is tested
is the deviation of the points from their baseline.

Only the products judged under the sensor's calibration in force count, from the first
product after the last change of its ``calibration_id`` (a recalibration, or a rollback,
is a known change and restarts the baseline, never an alarm; a master check's small
correction of a slow drift continues its parent's test), and of those the latest
``window`` (:data:`WINDOW_PRODUCTS`): the reads are index ranges whose cost does not grow
with the store; of a sensor with many points, :data:`POINTS_PER_SENSOR` of them. The
points' positions are averaged per product and the engine's closed-form CUSUM runs over
them.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.engine.change_point import (
    CHANGED,
    DEFAULT_PARAMS,
    NOT_ENOUGH,
    CusumParams,
    SensorCusum,
    sensor_cusum,
)
from backend.engine.frames import AXES
from backend.services.errors import InvalidError
from backend.services.stations import get_station, sensors_of
from backend.services.times import utc
from db.models import CalibrationInputs, FeaturePoint, PointMeasurement, Product

#: By default, how many of the latest products of its calibration a sensor is tested on:
#: 18 days of the simulated line's 100 a day past the reference window. A store's raw rows
#: cost some 30 us each to read on these machines, so a year (5.8 million) is out of reach
#: of a request; a change stays named while it is inside the window.
WINDOW_PRODUCTS = 2_000
#: A sensor is tested on at most this many of its points, evenly spaced in the station's
#: order (the flexible sensor's 48 would cost 48 reads a product; a hand-eye or mount that
#: moved moves them all).
POINTS_PER_SENSOR = 8
#: By default, the latest products of each sensor's CUSUM series the answer carries.
SERIES_PRODUCTS = 300


@dataclass(frozen=True)
class ProductRef:
    """A stored product: its id, serial and when it was measured (UTC)."""

    id: int
    serial: str
    measured_at: datetime


@dataclass(frozen=True)
class SensorChange:
    """One sensor's test.

    Attributes
    ----------
    sensor, kind : str
    status : str
        ``"in control"``, ``"changed"`` or ``"not enough products"``.
    calibration_id : int or None
        The calibration its tested products were judged with (none: no products).
    products : int
        How many products were tested: the latest ``window`` of that calibration's.
    first : ProductRef or None
        The first of them.
    changed_from : ProductRef or None
        The estimated first product of the change (a ``"changed"`` sensor).
    alarm_at : ProductRef or None
        The product at which the test crossed its limit.
    axis : str or None
        The axis (``x``, ``y``, ``z``, base frame) whose sum crossed first.
    shift_mm : list of float or None
        Mean shift of the sensor's points since ``changed_from``, per axis, base frame, mm.
    series_start : int
        Index among the tested products of the first value of ``upper`` and ``lower``.
    upper, lower : list of list of float
        ``C+`` and ``C-`` per product and axis (x, y, z), the latest
        ``series`` (default :data:`SERIES_PRODUCTS`) past the reference window.
    """

    sensor: str
    kind: str
    status: str
    calibration_id: int | None
    products: int
    first: ProductRef | None
    changed_from: ProductRef | None
    alarm_at: ProductRef | None
    axis: str | None
    shift_mm: list[float] | None
    series_start: int
    upper: list[list[float]]
    lower: list[list[float]]

    def as_json(self) -> dict[str, Any]:
        out = dict(self.__dict__)
        for name in ("first", "changed_from", "alarm_at"):
            ref = out[name]
            out[name] = None if ref is None else dict(ref.__dict__)
        return out


def limits(params: CusumParams = DEFAULT_PARAMS) -> dict[str, float | int]:
    """The test's settings, as the answer gives them."""
    return {
        "k": params.k,
        "h": params.h,
        "reference_products": params.reference_products,
        "lag_products": params.lag_products,
        "arl0_products": params.arl0,
    }


def _sensor_rows(
    session: Session, point_ids: list[int], window: int
) -> tuple[list[int], int | None, np.ndarray]:
    """Per product of the sensor's calibration in force, the latest ``window`` of them in
    production order: product ids, that calibration's id, and the mean base-frame position
    of the sensor's points ``point_ids`` (n, 3).

    Every read is an index range of ``(point_id, measured_at)``, so the cost grows with
    ``window`` and the sensor's points, not with the store. A product without every point
    of the sensor (none is stored so) is left out.
    """
    pm = PointMeasurement
    # the latest products, newest first, by the sensor's first point: where its
    # calibration last changed within them is where its test starts
    latest = session.execute(
        select(pm.calibration_id, pm.measured_at, pm.product_id)
        .where(pm.point_id == point_ids[0])
        .order_by(pm.measured_at.desc(), pm.product_id.desc())
        .limit(window)
    ).all()
    if not latest:
        return [], None, np.empty((0, 3))
    calibration_id = int(latest[0][0])
    lineage = _lineage(session, calibration_id, {int(row[0]) for row in latest})
    same = next((i for i, row in enumerate(latest) if row[0] not in lineage), len(latest))
    start = latest[same - 1][1]
    order = np.array([int(r[2]) for r in reversed(latest[:same])], dtype=np.int64)
    sorted_ids = np.argsort(order)
    by_id = order[sorted_ids]
    sums, counts = np.zeros((len(order), 3)), np.zeros(len(order), dtype=int)
    connection = session.connection()
    # one index range per point: with a long IN list SQLite's planner scans the table
    for point_id in point_ids:
        rows = connection.execute(
            select(pm.product_id, pm.base_x, pm.base_y, pm.base_z).where(
                pm.point_id == point_id,
                pm.calibration_id.in_(lineage),
                pm.measured_at >= start,
            )
        ).all()
        if not rows:
            continue
        values = np.array(rows, dtype=float)
        product_ids = values[:, 0].astype(np.int64)
        at = np.minimum(np.searchsorted(by_id, product_ids), len(order) - 1)
        known = by_id[at] == product_ids
        k = sorted_ids[at[known]]
        sums[k] += values[known, 1:]
        counts[k] += 1
    complete = counts == len(point_ids)
    return [int(v) for v in order[complete]], calibration_id, sums[complete] / len(point_ids)


def _lineage(session: Session, calibration_id: int, seen: set[int]) -> set[int]:
    """``calibration_id`` and the calibrations it continues: a master check's correction
    (``inputs.master_check_id``, :mod:`backend.services.master_checks`) continues its
    parent's test (a small correction of a slow drift, not a move), any other calibration
    starts a new one. Only the ids among ``seen`` (the window's) are followed."""
    lineage = {calibration_id}
    current = calibration_id
    while True:
        inputs = session.scalar(
            select(CalibrationInputs.inputs).where(CalibrationInputs.calibration_id == current)
        )
        parent = (inputs or {}).get("parent_calibration_id")
        if (inputs or {}).get("master_check_id") is None or parent is None:
            return lineage
        if int(parent) not in seen or int(parent) in lineage:
            return lineage
        lineage.add(int(parent))
        current = int(parent)


def _refs(session: Session, ids: set[int]) -> dict[int, ProductRef]:
    if not ids:
        return {}
    rows = session.execute(
        select(Product.id, Product.serial, Product.measured_at).where(Product.id.in_(ids))
    ).all()
    return {int(i): ProductRef(int(i), s, utc(m)) for i, s, m in rows}


def _series(result: SensorCusum, start: int) -> tuple[list[list[float]], list[list[float]]]:
    return (
        [[round(float(v), 4) for v in row] for row in result.upper[start:]],
        [[round(float(v), 4) for v in row] for row in result.lower[start:]],
    )


def change_points(
    session: Session,
    station_id: int,
    params: CusumParams = DEFAULT_PARAMS,
    series: int = SERIES_PRODUCTS,
    window: int = WINDOW_PRODUCTS,
) -> list[SensorChange]:
    """The change-point test of every sensor of the station, in the station's sensor order,
    over the latest ``window`` products of its calibration in force; each with the latest
    ``series`` values of its sums.

    Raises
    ------
    InvalidError
        The engine refuses ``params`` (the field it names).
    """
    answers = []
    for sensor in sensors_of(session, station_id):
        point_ids = list(
            session.scalars(
                select(FeaturePoint.id)
                .where(FeaturePoint.sensor_id == sensor.id)
                .order_by(FeaturePoint.id)
            )
        )
        if not point_ids:
            continue
        point_ids = point_ids[:: -(-len(point_ids) // POINTS_PER_SENSOR)]
        ids, calibration_id, values = _sensor_rows(session, point_ids, window)
        try:
            result = sensor_cusum(values.reshape(-1, 1, 3), params)
        except ValueError as exc:
            field = getattr(exc, "field", "params")
            raise InvalidError(str(exc), field) from exc
        tested = max(len(ids) - params.reference_products, 0)
        start = len(ids) - min(tested, series)
        upper, lower = _series(result, start)
        changed = result.status == CHANGED
        assert not changed or (result.change_index is not None and result.alarm_index is not None)
        wanted = {ids[0]} if ids else set()
        if changed:
            wanted |= {ids[result.change_index or 0], ids[result.alarm_index or 0]}
        refs = _refs(session, wanted)
        answers.append(
            SensorChange(
                sensor=sensor.name,
                kind=sensor.kind,
                status=result.status if ids else NOT_ENOUGH,
                calibration_id=calibration_id,
                products=len(ids),
                first=refs[ids[0]] if ids else None,
                changed_from=refs[ids[result.change_index or 0]] if changed else None,
                alarm_at=refs[ids[result.alarm_index or 0]] if changed else None,
                axis=AXES[result.axis or 0] if changed else None,
                shift_mm=None
                if result.shift_mm is None
                else [round(float(v), 4) for v in result.shift_mm],
                series_start=start,
                upper=upper,
                lower=lower,
            )
        )
    return answers


def station_change_points(
    session: Session,
    station_name: str,
    params: CusumParams = DEFAULT_PARAMS,
    series: int = SERIES_PRODUCTS,
    window: int = WINDOW_PRODUCTS,
) -> dict[str, Any]:
    """:func:`change_points` of the station named ``station_name`` (not found: 404), as the
    REST answer: the sensors, how many have changed, and the test's limits."""
    station = get_station(session, station_name)
    sensors = change_points(session, station.id, params, series, window)
    return {
        "station": station.name,
        "sensors": [s.as_json() for s in sensors],
        "changed": [s.sensor for s in sensors if s.status == CHANGED],
        "limits": limits(params),
    }
